# Set-up is part of every target: on a fresh clone `make test` or `make demo` is all you need.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test lint bench demo clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[test,runtime,bench,nn,onnx,ray,lsp,sb3,browser]"
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/pytest

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python -m bench
	$(BIN)/python -m bench.runtime_bench
	$(BIN)/python -m bench.startup_bench
	$(BIN)/python -m bench.lsp_bench
	$(BIN)/python -m bench.distributed_bench
	$(BIN)/python -m bench.sweep_bench
	$(BIN)/python -m bench.fingerprint_bench
	$(BIN)/python -m bench.nn_bench --timeout 10 --naive 3 --naive-timeout 20

demo: $(STAMP)
	@echo "== bpc check on every shipped rules file (exit 0 = proved free of violations, 1 = violation found)"
	@for f in rules/examples/*.bp rules/turtlebot/*.bp rules/aurora/*.bp; do \
	  $(BIN)/bpc check -q $$f > /dev/null 2>&1; echo "   exit $$?  $$f"; done
	@echo
	@echo "== the deliberate deadlock: ObstacleAhead + BothSidesNear (rules/turtlebot/conflict.bp)"
	@$(BIN)/bpc check rules/turtlebot/conflict.bp || echo "   (exit $$?: the deadlock above is the expected finding)"
	@echo
	@echo "== bpc run: the guarded Turtlebot agent, 20 episodes"
	@$(BIN)/bpc run rules/turtlebot/guarded.bp --episodes 20 --out out/demo/run -q
	@echo
	@echo "== the Turtlebot experiment, quick version"
	@$(BIN)/bpc experiment turtlebot --quick --out out/demo/turtlebot
	@echo
	@echo "== the Aurora experiment (scavenger mode vs PCC-IXP), quick version"
	@$(BIN)/bpc experiment aurora --quick --out out/demo/aurora
	@echo
	@echo "done. Look at:"
	@echo "   out/demo/run/summary.json, out/demo/run/episodes.csv"
	@echo "   out/demo/turtlebot/report.md and its figures collisions.png, solved.png, steps.png"
	@echo "   out/demo/aurora/report.md and its figures rates.png, competition.png, policies.png"
	@echo "   docs/ for the guide (start with docs/index.md)"

clean:
	rm -rf $(VENV) build *.egg-info
