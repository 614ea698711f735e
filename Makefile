# Two entry points, both self-installing and idempotent:
#   make demo   carve a code into a built-in shape and write mesh, render and report
#   make test   run the test suite
#   make lock   refresh requirements.lock from pyproject.toml and run the suite on a fresh install of it
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench setup lock clean

setup: $(STAMP)

$(STAMP): pyproject.toml requirements.lock scripts/setup.sh
	bash scripts/setup.sh $(PY) $(VENV)
	touch $(STAMP)

# exit 1 is a finished demo whose target was not met (written, and said so): not a make error
demo: $(STAMP)
	$(BIN)/shadowqr demo --out demo_out || [ $$? -eq 1 ]

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python -m bench

lock:
	bash scripts/lock.sh $(PY)

clean:
	rm -rf $(VENV) .venv-lock demo_out
