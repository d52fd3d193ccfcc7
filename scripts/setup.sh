#!/usr/bin/env bash
# Set up allsky on a fresh Debian machine: libLLVM 19 for Dr.Jit, a virtual
# environment at .venv with the package installed. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

have_llvm19() {
    compgen -G "/usr/lib/*-linux-gnu/libLLVM-19.so*" >/dev/null || compgen -G "/usr/lib/*-linux-gnu/libLLVM.so.19*" >/dev/null
}
if ! have_llvm19; then
    echo "setup: installing libllvm19 (Dr.Jit's LLVM backend needs LLVM >= 16)" >&2
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libllvm19 >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv" >&2
    python3 -m venv .venv
fi

stamp=.venv/.allsky-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    echo "setup: installing allsky and its dependencies into .venv" >&2
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q -e ".[test]"
    touch "$stamp"
fi
