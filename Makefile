# Shorthands for the README's two commands (dev.py needs only Python 3.11; make is optional).
PYTHON ?= python3.11

.PHONY: demo test env clean
demo:
	$(PYTHON) dev.py demo $(ARGS)
test:
	$(PYTHON) dev.py test $(ARGS)
env:
	$(PYTHON) dev.py env
clean:
	rm -rf .venv build *.egg-info
