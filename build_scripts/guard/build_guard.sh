#!/bin/sh
# Rebuild the guard library shipped in this folder (run from anywhere; needs a C compiler).
# The FMU build uses the committed fmi_guard_linux64.so, so that building FMUs needs none;
# tests/test_guard.py rebuilds it with these flags and checks it matches when the compiler is
# the one recorded in compiler.txt.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
${CC:-cc} -std=c11 -O2 -Wall -Wno-unused-parameter -Wno-format-truncation -shared -fPIC \
    -fvisibility=hidden -ffile-prefix-map="$here"=. -I"$here/fmi2" -o "${1:-$here/fmi_guard_linux64.so}" "$here/fmi_guard.c" -ldl
