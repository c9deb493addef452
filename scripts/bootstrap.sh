#!/usr/bin/env bash
# Create ./.venv and install Trilha with everything it needs, system library included.
# Idempotent: a second run only re-checks. Used by `make demo` and `make test`.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}

# open3d's wheel links against libusb-1.0 (Debian package libusb-1.0-0).
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0'; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "bootstrap: installing libusb-1.0-0 (needed by open3d)" >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q libusb-1.0-0 >/dev/null \
      || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q libusb-1.0-0 >/dev/null; }
  else
    echo "bootstrap: open3d needs the system library libusb-1.0 and it is missing." >&2
    echo "bootstrap: install it as root, e.g.  sudo apt-get install libusb-1.0-0  (Debian/Ubuntu)" >&2
    exit 1
  fi
fi

if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
stamp=.venv/.trilha-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e '.[test]'
  # Compile the numba kernels now (seconds, once) so that no first plan pays for it.
  .venv/bin/python -c "from planners.warmup import warm_up; warm_up(); from mapping.voxel_map import warm_up as w; w()"
  touch "$stamp"
fi
