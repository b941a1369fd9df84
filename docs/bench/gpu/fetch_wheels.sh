#!/usr/bin/env bash
# Fetch, on this machine, the wheels that the device image lacks (docs/bench/gpu/README.md).
# Run once from the repository root; .whl/ is ignored by git (.git/info/exclude) and is carried
# to the device by `run(carry=[".whl"])`. Both wheels are pure Python (py3-none-any).
set -euo pipefail
grep -qx "/.whl/" .git/info/exclude 2>/dev/null || echo "/.whl/" >> .git/info/exclude
rm -rf .whl
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
  --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux2014_x86_64 \
  -d .whl jax-md==0.2.29 jraph==0.0.6.dev0
ls -l .whl
