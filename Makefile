# The two commands a newcomer needs: `make demo` (the main job) and `make test` (the suite).
# Both run the one setup step first; it is idempotent and quick once done.
PY := .venv/bin/python

.PHONY: setup demo test

setup:
	bash scripts/setup.sh

demo: setup
	$(PY) -m ddpp_bench.run --task PlanarReach6-v0 --algo duel_ddpp --seed 0 --iterations 3 --out-root runs/demo
	$(PY) -m ddpp_bench.leaderboard --runs runs/demo

# pytest exits 5 when it collects no test: that is a failure here, never a silent pass.
test: setup
	$(PY) -m pytest -q
