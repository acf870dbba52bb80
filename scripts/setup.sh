#!/usr/bin/env bash
# Set up everything the project needs on a fresh clone: the EGL/OpenGL stack, Xvfb with xdotool,
# FriBiDi and the CJK fonts (text in any script), libjack (psychtoolbox's audio module links it),
# R with lme4 and lmerTest (the mixed models' tests compare with them) as Debian packages (needs
# root or sudo), and a virtual environment with the project.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
EXTRAS=${EXTRAS:-test}

if ! ldconfig -p | grep -q 'libEGL.so.1' || ! ldconfig -p | grep -q 'libEGL_mesa.so.0' \
    || ! command -v Xvfb >/dev/null || ! command -v xdotool >/dev/null \
    || ! ldconfig -p | grep -q 'libfribidi.so.0' || ! ldconfig -p | grep -q 'libjack.so.0' \
    || [ ! -f /usr/share/fonts/opentype/noto/NotoSansCJK-Regular.ttc ] \
    || ! command -v Rscript >/dev/null || ! Rscript -e 'library(lme4); library(lmerTest)' >/dev/null 2>&1; then
    SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
    echo "setup: installing the EGL/OpenGL stack, Xvfb/xdotool (for the window tests), FriBiDi, the CJK fonts," \
        "libjack (psychtoolbox) and R with lme4, lmerTest" >&2
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
        libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri xvfb xdotool libfribidi0 fonts-dejavu-core fonts-noto-cjk \
        libjack-jackd2-0 r-base-core r-cran-lme4 r-cran-lmertest >/dev/null
fi

stamp="$VENV/.installed-$EXTRAS"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    [ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
    log="$VENV/pip-install.log"
    if ! "$VENV/bin/python" -m pip install -e ".[$EXTRAS]" >"$log" 2>&1; then
        cat "$log" >&2
        echo "setup: pip install failed (log above, also in $log)" >&2
        exit 1
    fi
    touch "$stamp"
fi
