# The two commands a newcomer needs: `make demo` (the main job) and `make test` (the suite);
# `make test-quick` is the suite's inner-loop tier.
# Both run the one setup step first; it is idempotent and quick once done.
PY := .venv/bin/python

.PHONY: setup demo test test-quick

setup:
	bash scripts/setup.sh

# The paper's cloth experiment for one seed (16 iterations, 2400 samples; about 9.5 min on 2 CPU
# cores, docs/benchmarks.md), then its leaderboard row, learning-curve plot and a video of a greedy episode.
# Re-running it continues or skips the finished run.
demo: setup
	$(PY) -m ddpp_bench.run --task FlipCloth-v0 --algo duel_ddpp --seed 0 --out-root runs/demo --resume --video
	$(PY) -m ddpp_bench leaderboard --runs runs/demo

# pytest exits 5 when it collects no test: that is a failure here, never a silent pass. The test
# files are spread over the cores (pytest-xdist; one file stays in one process, for its fixtures),
# the longest first (tests/conftest.py: LONGEST_FIRST).
XDIST := -n auto --dist loadfile --no-loadscope-reorder
test: setup
	$(PY) -m pytest -q $(XDIST)

# The inner loop's tier: every test not marked slow.
test-quick: setup
	$(PY) -m pytest -q $(XDIST) -m "not slow"
