# The README's two commands: `make demo` runs the main job (iapf-nav compare: the paper's
# Figure 3 and the benchmark), `make test` passes the tests. They need python3 (3.10+) with venv,
# GNU make and a package index.
# Both create .venv and install what they need; torch is installed first, so that
# stable-baselines3 finds it and pulls no other build.
#
# TORCH_INDEX: the wheel index torch alone is installed from. Empty (the default): the index pip
# is configured with, as for every other package; on PyPI for Linux x86_64 torch==2.13.0 is the
# CUDA build, with 15 nvidia-* packages, triton and cuda-* wheels (several GB). For the CPU build:
#   make test TORCH_INDEX=https://download.pytorch.org/whl/cpu
# It is passed as --index-url, not --extra-index-url, to the one pip command that installs torch:
# PyTorch's index also serves torch's own dependencies, and with both indexes pip would choose
# among both indexes' torch files by version order, not by the index asked for. An existing .venv
# keeps the torch it has (pip finds the pin satisfied): `make clean` first to switch builds.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
TORCH := torch==2.13.0
TORCH_INDEX ?=
TORCH_PIP := $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX)) $(TORCH)

.PHONY: demo test test-rllib lint venv clean notebooks

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

venv: $(BIN)/python

# the benchmark that compare writes includes every shipped learned model (models/*.zip), so demo
# needs the rl extra
demo: venv
	$(BIN)/pip install --quiet $(TORCH_PIP)
	$(BIN)/pip install --quiet -e ".[eval,render,rl]"
	$(BIN)/iapf-nav compare --out results

# the main suite, then the RLlib tests in their own venv (test-rllib, below)
test: venv
	$(BIN)/pip install --quiet $(TORCH_PIP)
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
	$(RLLIB_BIN)/pip install --quiet $(TORCH_PIP)
	$(RLLIB_BIN)/pip install --quiet "$(RAY)"
	$(RLLIB_BIN)/pip install --quiet -e . "pytest>=8" "$(RAY)"
	$(RLLIB_BIN)/python -c "import gymnasium, ray; print('rllib venv: ray', ray.__version__, 'gymnasium', gymnasium.__version__)"
	$(RLLIB_BIN)/python -m pytest -q -o addopts= tests/rllib

# the three notebooks executed in place at full size, so that their committed outputs (tables and
# figures) are those of the code and of the models now in models/; each runs from notebooks/, and
# 01 rewrites results/figure3.png as `make demo` does
notebooks: venv
	$(BIN)/pip install --quiet $(TORCH_PIP)
	$(BIN)/pip install --quiet -e ".[eval,render,rl,notebooks]"
	IAPF_NOTEBOOK_QUICK=0 $(BIN)/jupyter execute --inplace --timeout=900 \
		notebooks/01_reproduce_paper.ipynb notebooks/02_benchmark.ipynb notebooks/03_ppo_vs_iapf.ipynb

lint: venv
	$(BIN)/ruff check iapf_gym agents tests

clean:
	rm -rf $(VENV) $(RLLIB_VENV) results build *.egg-info
