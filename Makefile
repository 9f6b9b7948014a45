# Two entry points for a fresh machine: `make demo` and `make test`.
# Each bootstraps .venv/ and what it needs (open3d needs Debian's libusb-1.0-0).
PY := .venv/bin/python
STAMP := .venv/.installed

.PHONY: demo test test-fast bench clean-venv sysdeps

sysdeps:
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then \
	  if [ "$$(id -u)" = "0" ]; then \
	    (apt-get install -y libusb-1.0-0 || (apt-get update && apt-get install -y libusb-1.0-0)); \
	  else echo "open3d needs libusb-1.0-0: run 'sudo apt-get install -y libusb-1.0-0'"; fi; \
	fi

$(STAMP): pyproject.toml
	@test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $(STAMP)

demo: sysdeps $(STAMP)
	.venv/bin/stereolaser demo --out demo-output

test: sysdeps $(STAMP)
	$(PY) -m pytest

# The edit loop: everything but the slow tests (tests/conftest.py marks them).
test-fast: sysdeps $(STAMP)
	$(PY) -m pytest -m "not slow"

bench: sysdeps $(STAMP)
	$(PY) benchmarks/run.py

clean-venv:
	rm -rf .venv
