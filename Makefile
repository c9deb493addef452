# The two commands a new user needs: `make demo` and `make test`.
# Both set up ./.venv (and the system library open3d needs) on first use.
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: demo test bench setup clean

setup:
	@bash scripts/bootstrap.sh

demo: setup
	@mkdir -p out
	$(VENV)/bin/trilha demo --world indoor-unstructured-3d --report out/demo-report.json --png out/demo-flight.png

test: setup
	$(PY) -m pytest -q

bench: setup
	$(VENV)/bin/trilha bench planners --runs 5
	$(VENV)/bin/trilha bench mapping
	$(VENV)/bin/trilha bench inflation
	$(VENV)/bin/trilha bench sitl

clean:
	rm -rf $(VENV) out build *.egg-info
