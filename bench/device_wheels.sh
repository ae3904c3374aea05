#!/bin/bash
# Run HERE (where pip reaches the registry) before bench/device_check.sh: the pure-Python packages teamgail needs
# that the accelerator machine's image lacks (it has torch, numpy, scipy, h5py, matplotlib, tensorboard, tqdm, rich,
# imageio, scikit-learn, pytest), as wheels in .whl/ (git-ignored through .git/info/exclude), for its Python 3.12.
set -euo pipefail
cd "$(dirname "$0")/.."
grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
mkdir -p .whl
for pkg in gymnasium pettingzoo farama-notifications tyro docstring-parser shtab typeguard; do
  python3 -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_17_x86_64 --platform any -d .whl "$pkg"
done
ls .whl
