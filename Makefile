# The README's two commands: `make demo` runs the main job (iapf-nav compare: the paper's
# Figure 3 and the benchmark), `make test` passes the tests.
# Both create .venv and install what they need; torch is pinned to the CPU build first so that
# stable-baselines3 does not pull a multi-GB CUDA build.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
TORCH := torch==2.13.0

.PHONY: demo test test-rllib lint venv clean notebooks

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

venv: $(BIN)/python

# the benchmark that compare writes includes every shipped learned model (models/*.zip), so demo
# needs the rl extra
demo: venv
	$(BIN)/pip install --quiet $(TORCH)
	$(BIN)/pip install --quiet -e ".[eval,render,rl]"
	$(BIN)/iapf-nav compare --out results

# the main suite, then the RLlib tests in their own venv (test-rllib, below)
test: venv
	$(BIN)/pip install --quiet $(TORCH)
	$(BIN)/pip install --quiet -e ".[test]"
	$(BIN)/ruff check iapf_gym agents tests
	$(BIN)/python -m pytest -q
	$(MAKE) test-rllib

# RLlib PPO over the native vector env on a local Ray instance (tests/rllib, about 1-2 min): its
# own venv, since ray[rllib] pins gymnasium (1.2.2 for ray 2.60) and the main venv runs the
# newest; the project is installed with its dependencies, which accept that gymnasium
RLLIB_VENV := .venv-rllib
RLLIB_BIN := $(RLLIB_VENV)/bin
RAY := ray[rllib]==2.60.1

$(RLLIB_BIN)/python:
	$(PYTHON) -m venv $(RLLIB_VENV)
	$(RLLIB_BIN)/python -m pip install --quiet --upgrade pip

test-rllib: $(RLLIB_BIN)/python
	$(RLLIB_BIN)/pip install --quiet $(TORCH)
	$(RLLIB_BIN)/pip install --quiet "$(RAY)"
	$(RLLIB_BIN)/pip install --quiet -e . "pytest>=8" "$(RAY)"
	$(RLLIB_BIN)/python -c "import gymnasium, ray; print('rllib venv: ray', ray.__version__, 'gymnasium', gymnasium.__version__)"
	$(RLLIB_BIN)/python -m pytest -q -o addopts= tests/rllib

# the three notebooks executed in place at full size, so that their committed outputs (tables and
# figures) are those of the code and of the models now in models/; each runs from notebooks/, and
# 01 rewrites results/figure3.png as `make demo` does
notebooks: venv
	$(BIN)/pip install --quiet $(TORCH)
	$(BIN)/pip install --quiet -e ".[eval,render,rl,notebooks]"
	IAPF_NOTEBOOK_QUICK=0 $(BIN)/jupyter execute --inplace --timeout=900 \
		notebooks/01_reproduce_paper.ipynb notebooks/02_benchmark.ipynb notebooks/03_ppo_vs_iapf.ipynb

lint: venv
	$(BIN)/ruff check iapf_gym agents tests

clean:
	rm -rf $(VENV) $(RLLIB_VENV) results build *.egg-info
