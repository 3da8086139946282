#!/usr/bin/env bash
# Regenerate requirements/lock.txt: the exact versions (with hashes) of everything the
# README's two commands and .ci/run install -- prioctl's dependencies and every extra
# (plots, test, dev, docs, ros, dask, render) and the build tools (requirements/build.in) --
# for Python 3.11 on Linux x86-64, resolved from pyproject.toml's ranges by uv.
#
#   bash requirements/lock.sh                          # keep the pins, add what is new
#   bash requirements/lock.sh --upgrade                # every package to its newest release
#   bash requirements/lock.sh --upgrade-package mujoco # one package
#
# A lock that moves MuJoCo, NumPy, Pinocchio or numba moves the main job's episodes:
# regenerate the reference of tests/test_reproduce.py in the same commit
# (python tests/reference.py).
set -euo pipefail
cd "$(dirname "$0")/.."
command -v uv >/dev/null 2>&1 || python3 -m pip install -q "uv>=0.5"
uv pip compile pyproject.toml requirements/build.in --all-extras \
  --python-version 3.11 --python-platform x86_64-manylinux_2_28 \
  --generate-hashes -o requirements/lock.txt "$@"
