#!/bin/sh
# Rebuild the guard libraries shipped in this folder (run from anywhere; needs a C compiler):
#   sh build_guard.sh [FMI2_OUT [FMI3_OUT]]
# FMI2_OUT (default fmi_guard_linux64.so here): the FMI 2.0 guard, fmi_guard.c;
# FMI3_OUT (default fmi3_guard_linux64.so here): the FMI 3.0 guard, fmi3_guard.c.
# Each is its version's entry points compiled together with the core both share (guard_core.c,
# its interface guard_core.h), against the standard's headers of its version (fmi2/, fmi3/).
# The FMU build uses the committed .so files, so that building FMUs needs no compiler;
# tests/test_guard.py and .ci/run rebuild them with these flags and check they match when the
# compiler is the one recorded in compiler.txt.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
build() {   # build VERSION_HEADER_DIR OUTPUT SOURCE
    ${CC:-cc} -std=c11 -O2 -Wall -Wno-unused-parameter -Wno-format-truncation -shared -fPIC \
        -fvisibility=hidden -ffile-prefix-map="$here"=. -I"$here/$1" -o "$2" "$here/$3" "$here/guard_core.c" -ldl
}
build fmi2 "${1:-$here/fmi_guard_linux64.so}" fmi_guard.c
build fmi3 "${2:-$here/fmi3_guard_linux64.so}" fmi3_guard.c
