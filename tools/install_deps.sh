#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Installs the Debian packages samor needs to build, test and run, skipping those present.
# Runs apt-get as root directly, otherwise through sudo; `apt-get update` only if a first
# install attempt fails (stale package lists).
set -euo pipefail

packages=(cmake ninja-build g++ python3 libeigen3-dev libxsimd-dev catch2 libbenchmark-dev
          nlohmann-json3-dev libstb-dev libcli11-dev
          clang libclang-rt-dev   # clang + libFuzzer: the fuzz.bvh_reader_60s test
          python3-dev pybind11-dev python3-numpy python3-pytest)  # the Python module and its tests

if ! command -v dpkg-query >/dev/null 2>&1; then
  echo "install_deps: no dpkg-query (not Debian/Ubuntu); install these yourself: ${packages[*]}" >&2
  exit 0
fi

missing=()
for p in "${packages[@]}"; do
  status=$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null || true)
  if [[ "$status" != "install ok installed" ]]; then
    missing+=("$p")
  fi
done

# For single tests (cli.view_in_browser: the viewer page in headless Chromium; the three.js
# check); when they cannot be installed the test run says which check was skipped.
# assimp-utils: io.export_reads_in_assimp (Assimp's reader of what samor writes); assimp-testmodels:
# three BSD-licensed BVH captures the tests read where ../shared is absent.
# libopenmpi-dev, openmpi-bin: `mpirun -np N samor train` (data-parallel) and cli.mpi_data_parallel.
optional=(chromium assimp-utils assimp-testmodels libopenmpi-dev openmpi-bin)
# Blender (io.export_imports_into_blender, the reference BVH client) only on request: 155 packages,
# 80 MB, minutes of a test run's set-up; without it the test run lists that check as skipped.
[[ "${SAMOR_WITH_BLENDER:-0}" == 1 ]] && optional+=(blender)
# Node and npm for io.export_reads_in_threejs, only where no node is on the PATH (a node from
# elsewhere is kept).
command -v node >/dev/null 2>&1 || optional+=(nodejs npm)
missing_optional=()
for p in "${optional[@]}"; do
  status=$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null || true)
  [[ "$status" == "install ok installed" ]] || missing_optional+=("$p")
done

if ((${#missing[@]} == 0 && ${#missing_optional[@]} == 0)); then
  echo "install_deps: all ${#packages[@]} packages present (${packages[*]}), and ${optional[*]}"
  exit 0
fi

if [[ "$(id -u)" == 0 ]]; then
  sudo=()
elif command -v sudo >/dev/null 2>&1; then
  sudo=(sudo)
elif ((${#missing[@]} == 0)); then
  echo "install_deps: WARNING: ${missing_optional[*]} missing, and not root and no sudo to install it; the checks that need it will be skipped" >&2
  exit 0
else
  echo "install_deps: missing ${missing[*]}, and not root and no sudo to install them" >&2
  exit 1
fi

export DEBIAN_FRONTEND=noninteractive
if ((${#missing[@]} > 0)); then
  echo "install_deps: installing ${missing[*]}"
  if ! "${sudo[@]}" apt-get install -y --no-install-recommends "${missing[@]}"; then
    echo "install_deps: install failed; running apt-get update and retrying"
    "${sudo[@]}" apt-get update
    "${sudo[@]}" apt-get install -y --no-install-recommends "${missing[@]}"
  fi
fi
if ((${#missing_optional[@]} > 0)); then
  echo "install_deps: installing ${missing_optional[*]} (for the browser test)"
  "${sudo[@]}" apt-get install -y --no-install-recommends "${missing_optional[@]}" ||
    echo "install_deps: WARNING: could not install ${missing_optional[*]}; cli.view_in_browser or io.export_reads_in_threejs will be skipped" >&2
fi
echo "install_deps: done"
