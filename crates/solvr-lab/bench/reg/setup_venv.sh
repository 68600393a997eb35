#!/usr/bin/env bash
# Builds the bench-only Open3D environment (never used by CI or the library).
set -euo pipefail
VENV="${VENV:-/work/main/target/venv-open3d}"
if ! ldconfig -p | grep -q libusb-1.0.so.0; then
  # open3d's wheel links libusb; without it `import open3d` fails with ImportError.
  apt-get install -y libusb-1.0-0 >/dev/null
fi
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
fi
"$VENV/bin/pip" install -q open3d numpy
"$VENV/bin/python" -c 'import open3d, numpy; print("open3d", open3d.__version__)'
