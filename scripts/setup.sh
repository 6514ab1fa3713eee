#!/usr/bin/env bash
# Set-up on a fresh machine, idempotent: a second run does nothing.
#   1. system packages for open3d and headless VTK (installed when missing and we are root);
#      with --browser also headless Chromium and its driver, for the study site's browser test
#   2. a virtual environment in .venv (Python 3.11)
#   3. the pinned install from requirements.lock (torch pinned in the same pip command)
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(libusb-1.0-0 libgl1 libegl1 libgl1-mesa-dri)
if [ "${1:-}" = "--browser" ]; then
  APT_PACKAGES+=(chromium chromium-driver)
fi
missing=()
for pkg in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing system packages: ${missing[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  else
    echo "setup: WARNING: missing system packages ${missing[*]}; install them with:" >&2
    echo "       sudo apt-get install -y --no-install-recommends ${missing[*]}" >&2
  fi
fi

PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $($PYTHON --version)"
  "$PYTHON" -m venv .venv
fi

stamp=".venv/.installed-$(cat requirements.lock pyproject.toml | sha256sum | cut -c1-16)"
if [ ! -f "$stamp" ]; then
  echo "setup: installing the pinned environment (requirements.lock) into .venv"
  .venv/bin/python -m pip install -q -r requirements.lock
  .venv/bin/python -m pip install -q --no-deps --no-build-isolation -e .
  .venv/bin/python -m pip check
  rm -f .venv/.installed-*
  touch "$stamp"
else
  echo "setup: environment up to date (.venv)"
fi
