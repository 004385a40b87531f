# Set-up and everyday commands. Every target creates or reuses .venv/ and installs
# what it needs from requirements.txt, so a fresh clone needs only Python 3.12 and make.

VENV      := .venv
PY        := $(VENV)/bin/python
STAMP     := $(VENV)/.installed
PYTHON312 ?= $(shell for p in python3.12 $$HOME/.pyenv/versions/3.12*/bin/python; do \
               $$p -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null \
               && { echo $$p; break; }; done)
# Two cores: keep each process's torch to one thread unless told otherwise.
export OMP_NUM_THREADS ?= 1

# The robot's stack (requirements-robot-stack.txt): Ubuntu 24.04 apt versions and the floors
# of requirements-robot.txt, in its own venv. matplotlib 3.6.3 (apt's) has no Python 3.12
# wheel: pip builds it against the system's freetype and qhull (libfreetype-dev,
# libqhull-dev), as Ubuntu's python3-matplotlib is built.
ROBOT_VENV  := .venv-robot
ROBOT_PY    := $(ROBOT_VENV)/bin/python
ROBOT_STAMP := $(ROBOT_VENV)/.installed
MPLSETUP    := $(ROBOT_VENV)/mplsetup.cfg

.PHONY: venv robot-venv triton-venv demo test test-slow lint test-robot-stack test-triton bench results fixture-model figures clean

venv: $(STAMP)

$(STAMP): requirements.txt
	@test -n "$(PYTHON312)" || { echo "error: Python 3.12 not found (ROS 2 Jazzy needs it); set PYTHON312=/path/to/python3.12" >&2; exit 2; }
	test -x $(PY) || $(PYTHON312) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

robot-venv: $(ROBOT_STAMP)

$(ROBOT_STAMP): requirements-robot-stack.txt
	@test -n "$(PYTHON312)" || { echo "error: Python 3.12 not found (ROS 2 Jazzy needs it); set PYTHON312=/path/to/python3.12" >&2; exit 2; }
	@pkg-config --exists freetype2 qhull_r || { echo "error: building matplotlib 3.6.3 needs the system's freetype and qhull: apt-get install libfreetype-dev libqhull-dev pkg-config" >&2; exit 2; }
	test -x $(ROBOT_PY) || $(PYTHON312) -m venv $(ROBOT_VENV)
	printf '[libs]\nsystem_freetype = true\nsystem_qhull = true\n' > $(MPLSETUP)
	$(ROBOT_PY) -m pip install --quiet --upgrade pip
	MPLSETUPCFG=$(abspath $(MPLSETUP)) $(ROBOT_PY) -m pip install --quiet -r requirements-robot-stack.txt
	$(ROBOT_PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(ROBOT_STAMP)

# The whole suite on the robot's stack; CLIP_STATE_ROBOT_STACK=1 lets a test that cannot run
# there (and says why) skip itself.
test-robot-stack: $(ROBOT_STAMP)
	CLIP_STATE_ROBOT_STACK=1 $(ROBOT_PY) -m pytest -q -m "not triton" test

# The Triton encoder server's environment: .venv plus PyTriton on numpy 1.26 (see
# requirements-triton.txt for why it is separate). .venv's packages are seen through a .pth.
TRITON_VENV  := .venv-triton
TRITON_PY    := $(TRITON_VENV)/bin/python
TRITON_STAMP := $(TRITON_VENV)/.installed

triton-venv: $(TRITON_STAMP)

$(TRITON_STAMP): requirements-triton.txt $(STAMP)
	test -x $(TRITON_PY) || $(PYTHON312) -m venv $(TRITON_VENV)
	echo "import site; site.addsitedir('$(abspath $(VENV))/lib/python3.12/site-packages')" \
	  > $(TRITON_VENV)/lib/python3.12/site-packages/zz_project_venv.pth
	$(TRITON_PY) -m pip install --quiet --no-deps -r requirements-triton.txt
	touch $(TRITON_STAMP)

demo: $(STAMP)
	$(PY) -m clip_state_recognition.demo

test: $(STAMP)
	$(PY) -m pytest -q -m "not triton and not slow" test

# Slow tests: ViT-B-32 encoder backends (export and quantisation), the installed demo end to
# end, the demo bag through onnxruntime and bundle nodes.
test-slow: $(STAMP)
	$(PY) -m pytest -q -m "slow and not triton" test

# ruff (ruff.toml), mypy and the import-linter layer contracts (setup.cfg); test/test_lint.py
# runs the same three under `make test`.
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m mypy
	$(VENV)/bin/lint-imports

# Tests over a real Triton server (started from .venv-triton, about 10 s per start), the
# client alone (test/serving) and installed nodes as its clients (test/ros).
test-triton: $(STAMP) $(TRITON_STAMP)
	CLIP_STATE_TRITON_PYTHON=$(abspath $(TRITON_PY)) $(PY) -m pytest -q -m triton test/serving test/ros

bench: $(STAMP) $(TRITON_STAMP)
	$(PY) -m clip_state_recognition.bench

results: $(STAMP)
	$(PY) -m clip_state_recognition.fixture.results
	$(PY) -m clip_state_recognition.fixture.render_gates

fixture-model: $(STAMP)
	OMP_NUM_THREADS=2 $(PY) -m clip_state_recognition.fixture.train

# The architecture figures (doc/figures/*.svg) from their Graphviz sources (apt-get install graphviz).
figures:
	for f in doc/figures/*.dot; do dot -Tsvg "$$f" -o "$${f%.dot}.svg"; done

clean:
	rm -rf build install log .pytest_cache
