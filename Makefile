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

.PHONY: venv demo test test-slow bench results fixture-model clean

venv: $(STAMP)

$(STAMP): requirements.txt
	@test -n "$(PYTHON312)" || { echo "error: Python 3.12 not found (ROS 2 Jazzy needs it); set PYTHON312=/path/to/python3.12" >&2; exit 2; }
	test -x $(PY) || $(PYTHON312) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m clip_state_recognition.demo

test: $(STAMP)
	$(PY) -m pytest -q -m "not slow" test

# Slow tests (ViT-B-32 encoder backends: export and quantisation take about a minute).
test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow test

bench: $(STAMP)
	$(PY) -m clip_state_recognition.bench

results: $(STAMP)
	$(PY) -m clip_state_recognition.fixture.results

fixture-model: $(STAMP)
	OMP_NUM_THREADS=2 $(PY) -m clip_state_recognition.fixture.train

clean:
	rm -rf build install log .pytest_cache
