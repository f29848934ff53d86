"""The evidence layer: what the benchmark publishes under results/, and nothing the product needs.

The stage table (``stages``), the claims and the statistics (``claims``, ``stats``); what a runs
folder holds (``collect``), the reference returns' computation (``reference``) and retraining
(``rerun``); the tables (``leaderboard``, ``diagnosis``, ``exploration_probe``,
``paper_figures``) and the sweeps behind them (``experiments``); the cross-machine checks
(``verdict_check``) and the archive (``results``). The core (tasks, agents, envs, training and
the commands a user trains with) never imports it (tests/test_structure.py).
"""
