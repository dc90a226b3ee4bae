#!/usr/bin/env bash
# Creates scripts/.venv with the pinned OpenCV + numpy used by the CamShift conformance
# and benchmark scripts, and the Python MCAP reader (with the lz4 and zstandard codecs
# it needs for compressed chunks) that checks our recordings, and Playwright (its own
# driver; the browser is Debian's chromium, from scripts/setup-system.sh) for the UI test. Idempotent: re-running only installs what is missing or differs.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
VENV="$HERE/.venv"
PYTHON="${PYTHON:-python3}"

# Pinned to versions published for CPython 3.11 (checked with `pip index versions`).
OPENCV_VERSION="5.1.0.95"
NUMPY_VERSION="2.4.6"
MCAP_VERSION="1.6.0"
LZ4_VERSION="4.4.5"
ZSTD_VERSION="0.26.0"
PLAYWRIGHT_VERSION="1.66.0"

if [[ ! -x "$VENV/bin/python" ]]; then
    "$PYTHON" -m venv "$VENV"
fi

want_ok() {
    "$VENV/bin/python" - "$OPENCV_VERSION" "$NUMPY_VERSION" "$MCAP_VERSION" "$LZ4_VERSION" "$PLAYWRIGHT_VERSION" <<'PY' 2>/dev/null
import sys
from importlib.metadata import version
ok = (version("opencv-python-headless") == sys.argv[1] and version("numpy") == sys.argv[2]
      and version("mcap") == sys.argv[3] and version("lz4") == sys.argv[4]
      and version("playwright") == sys.argv[5])
import cv2, numpy, mcap.reader, lz4.frame, playwright.sync_api  # noqa: F401  -- importable, not just listed
sys.exit(0 if ok else 1)
PY
}

if want_ok; then
    echo "setup-venv: $VENV already has opencv-python-headless==$OPENCV_VERSION numpy==$NUMPY_VERSION mcap==$MCAP_VERSION"
    exit 0
fi

"$VENV/bin/python" -m pip install --disable-pip-version-check --quiet \
    "numpy==$NUMPY_VERSION" "opencv-python-headless==$OPENCV_VERSION" \
    "mcap==$MCAP_VERSION" "lz4==$LZ4_VERSION" "zstandard==$ZSTD_VERSION" \
    "playwright==$PLAYWRIGHT_VERSION"

want_ok || { echo "setup-venv: install finished but cv2/numpy/mcap do not import at the pinned versions" >&2; exit 1; }
"$VENV/bin/python" -c 'import cv2, numpy; print("setup-venv: cv2", cv2.__version__, "numpy", numpy.__version__)'
