# Fresh machine: `make demo` and `make test`. Both go through `make setup`, which creates .venv
# with the ROS 2 wheels, torch==2.13.0 and this package installed editable (idempotent).
VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.setup-done

.PHONY: setup test demo clean

setup: $(STAMP)

$(STAMP): requirements.txt setup.py package.xml $(wildcard native/*.c native/*.h)
	test -x $(PY) || python3 -m venv $(VENV)
	touch $(VENV)/COLCON_IGNORE
	$(VENV)/bin/pip install --disable-pip-version-check -q -r requirements.txt
	$(VENV)/bin/pip install --disable-pip-version-check -q --no-deps --no-build-isolation -e .
	touch $(STAMP)

test: setup
	$(PY) -m pytest test

demo: setup
	$(VENV)/bin/ankle_demo

clean:
	rm -rf build install log .pytest_cache
