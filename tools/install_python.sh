#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Builds the samor Python package and installs it into a Python environment: the interpreter's
# site-packages (platlib), with the shipped model beside it.
#
#   tools/install_python.sh                    # Debian's /usr/bin/python3 (where install_deps.sh puts NumPy)
#   tools/install_python.sh ~/venv/bin/python  # a virtual environment (it needs numpy)
#
# Then `python3 -c "import samor; print(samor.Tokenizer.load())"` works from any directory. The
# build lives in build/python-<interpreter hash>/ so that several environments can be served.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
python="${1:-/usr/bin/python3}"
[[ -x "$python" ]] || python="$(command -v "$python" || true)"
[[ -n "$python" && -x "$python" ]] || { echo "install_python.sh: no Python interpreter '${1:-/usr/bin/python3}'" >&2; exit 1; }
python="$(cd "$(dirname "$python")" && pwd)/$(basename "$python")"
"$python" -c "import numpy" 2>/dev/null ||
  echo "install_python.sh: warning: $python has no numpy; samor's arrays need it (pip install numpy, or apt-get install python3-numpy)" >&2
platlib="$("$python" -c "import sysconfig; print(sysconfig.get_path('platlib'))")"
build="build/python-$(printf '%s' "$python" | cksum | cut -d' ' -f1)"
cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DSAMOR_BUILD_TESTS=OFF -DSAMOR_BUILD_BENCHMARKS=OFF \
      -DSAMOR_BUILD_EXAMPLES=OFF -DSAMOR_BUILD_PYTHON=ON -DPython3_EXECUTABLE="$python" -DSAMOR_PYTHON_INSTALL_DIR="$platlib" >/dev/null
cmake --build "$build" --target samor_python
cmake --install "$build" --component python
echo "install_python.sh: samor installed into $platlib/samor for $python"
(cd / && "$python" -c "import samor; print('import samor:', samor.__version__, samor.__file__)")
