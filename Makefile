# The two commands a newcomer needs: `make demo` (the main job) and `make test` (the suite).
# Both run the one setup step first; it is idempotent and quick once done.
PY := .venv/bin/python

.PHONY: setup demo test

setup:
	bash scripts/setup.sh

# The paper's cloth experiment for one seed (16 iterations, 2400 samples; ~10-15 min on 2 CPU
# cores), then its leaderboard row, learning-curve plot and a video of a greedy episode.
# Re-running it continues or skips the finished run.
demo: setup
	$(PY) -m ddpp_bench.run --task FlipCloth-v0 --algo duel_ddpp --seed 0 --out-root runs/demo --resume --video
	$(PY) -m ddpp_bench.leaderboard --runs runs/demo

# pytest exits 5 when it collects no test: that is a failure here, never a silent pass.
test: setup
	$(PY) -m pytest -q
