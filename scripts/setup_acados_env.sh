#!/usr/bin/env bash
# setup_acados_env.sh - offline build + Python env for acados / acados_template (HPIPM only).
#
# Usage:  setup_acados_env.sh ACADOS_SRC [VENV_DIR]
#   ACADOS_SRC  acados source tree WITH external/blasfeo and external/hpipm populated
#               (what `git clone --recursive` gives). acados is installed into ACADOS_SRC itself
#               (acados' convention: ACADOS_SRC/lib, ACADOS_SRC/include), the offline template
#               renderer into ACADOS_SRC/bin/t_renderer.
#   VENV_DIR    Python venv to create/reuse (default: ./.venv-acados)
#
# Environment overrides (all optional):
#   PYTHON=python3.11        interpreter used to create the venv
#   JOBS=2                   make -j
#   BLASFEO_TARGET=...       default: detected from /proc/cpuinfo (avx2+fma -> X64_INTEL_HASWELL)
#   HPIPM_TARGET=...         default: AVX if the CPU has avx, else GENERIC
#   CASADI_SPEC=casadi==3.8.2
#   ACADOS_COMMIT=<sha>      written to lib/git_commit_hash when the tree is not a git checkout
#   TERA_RENDERER_PY=...     path of the renderer (default: scripts/acados_tera_renderer.py beside this script)
#   EXTRA_CMAKE_ARGS="..."   appended to the cmake command line
#
# Needs network access to PyPI only (numpy, casadi, pytera, acados_template deps); nothing is
# downloaded from GitHub: acados_template's t_renderer download is replaced by acados_tera_renderer.py
# (pytera = PyO3 bindings of the Rust Tera engine).
set -euo pipefail

T0=$(date +%s)
log()  { printf '[setup_acados %4ds] %s\n' "$(( $(date +%s) - T0 ))" "$*"; }
die()  { printf '\n[setup_acados] ERROR: %s\n' "$*" >&2; exit 1; }
show_log_and_die() { echo "----- last 40 lines of $1 -----" >&2; tail -n 40 "$1" >&2; die "$2 (full log: $1)"; }

SCRIPT_DIR=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)

[ $# -ge 1 ] || die "usage: $0 ACADOS_SRC [VENV_DIR]   (ACADOS_SRC: acados source tree with external/blasfeo and external/hpipm)"
[ -d "$1" ] || die "ACADOS_SRC '$1' is not a directory"
ACADOS_SRC=$(cd "$1" && pwd)
VENV_DIR=${2:-$PWD/.venv-acados}
case "$VENV_DIR" in /*) ;; *) VENV_DIR="$PWD/$VENV_DIR" ;; esac
PYTHON=${PYTHON:-python3.11}
JOBS=${JOBS:-2}
CASADI_SPEC=${CASADI_SPEC:-casadi==3.8.2}
TERA_RENDERER_PY=${TERA_RENDERER_PY:-$SCRIPT_DIR/acados_tera_renderer.py}
BUILD_DIR="$ACADOS_SRC/build"
LOG_DIR="$ACADOS_SRC/build/logs"

# ---------------------------------------------------------------- 1. prerequisites
log "checking prerequisites"
command -v cmake >/dev/null 2>&1 || die "cmake not found in PATH (Debian: apt-get install cmake)"
command -v make  >/dev/null 2>&1 || die "make not found in PATH (Debian: apt-get install make)"
CC=${CC:-cc}
if ! command -v "$CC" >/dev/null 2>&1; then
    command -v gcc >/dev/null 2>&1 && CC=gcc || die "no C compiler found ('$CC' and gcc not in PATH; Debian: apt-get install build-essential)"
fi
tmpc=$(mktemp -d); trap 'rm -rf "$tmpc"' EXIT
printf '#include <stdio.h>\nint main(void){puts("ok");return 0;}\n' > "$tmpc/t.c"
"$CC" -O2 "$tmpc/t.c" -o "$tmpc/t" >/dev/null 2>&1 && "$tmpc/t" >/dev/null || die "C compiler '$CC' cannot compile/run a trivial program"
# acados_template compiles generated code with 'make' + 'gcc' (Makefile default CC=cc) at run time too
command -v "$PYTHON" >/dev/null 2>&1 || die "$PYTHON not found (set PYTHON=...)"
"$PYTHON" -c 'import venv, ensurepip' 2>/dev/null || die "$PYTHON lacks the venv/ensurepip modules (Debian: apt-get install python3-venv)"
[ -f "$ACADOS_SRC/CMakeLists.txt" ] && [ -d "$ACADOS_SRC/interfaces/acados_template/acados_template" ] || \
    die "$ACADOS_SRC does not look like an acados source tree"
[ -f "$ACADOS_SRC/external/blasfeo/CMakeLists.txt" ] || die "external/blasfeo is empty in $ACADOS_SRC (clone with --recursive / add the submodule)"
[ -f "$ACADOS_SRC/external/hpipm/CMakeLists.txt" ]   || die "external/hpipm is empty in $ACADOS_SRC (clone with --recursive / add the submodule)"
[ -f "$TERA_RENDERER_PY" ] || die "offline renderer not found at $TERA_RENDERER_PY (set TERA_RENDERER_PY)"
log "cmake: $(cmake --version | head -1) | make: $(make --version | head -1) | CC: $("$CC" --version | head -1)"

# ---------------------------------------------------------------- 2. targets
if [ -z "${BLASFEO_TARGET:-}" ]; then
    arch=$(uname -m)
    if [ "$arch" = x86_64 ]; then
        flags=$(grep -m1 '^flags' /proc/cpuinfo || true)
        if   [[ " $flags " == *" avx2 "* && " $flags " == *" fma "* ]]; then BLASFEO_TARGET=X64_INTEL_HASWELL
        elif [[ " $flags " == *" avx "* ]]; then BLASFEO_TARGET=X64_INTEL_SANDY_BRIDGE
        else BLASFEO_TARGET=X64_INTEL_CORE; fi
    elif [ "$arch" = aarch64 ]; then BLASFEO_TARGET=ARMV8A_ARM_CORTEX_A57
    else BLASFEO_TARGET=GENERIC; fi
fi
if [ -z "${HPIPM_TARGET:-}" ]; then
    if grep -qw avx /proc/cpuinfo 2>/dev/null; then HPIPM_TARGET=AVX; else HPIPM_TARGET=GENERIC; fi
fi
log "BLASFEO_TARGET=$BLASFEO_TARGET HPIPM_TARGET=$HPIPM_TARGET JOBS=$JOBS"

# ---------------------------------------------------------------- 3. build + install acados
mkdir -p "$BUILD_DIR" "$LOG_DIR"
log "cmake configure ($BUILD_DIR) -> log $LOG_DIR/cmake.log"
tb=$(date +%s)
# CMAKE_INSTALL_RPATH=$ORIGIN: libacados.so / libhpipm.so find libblasfeo/libhpipm next to them,
# so no LD_LIBRARY_PATH is needed when acados_template dlopen()s them by absolute path.
# shellcheck disable=SC2086
( cd "$BUILD_DIR" && cmake "$ACADOS_SRC" \
    -DCMAKE_BUILD_TYPE=Release \
    -DCMAKE_C_COMPILER="$(command -v "$CC")" \
    -DACADOS_WITH_QPOASES=OFF \
    -DBLASFEO_TARGET="$BLASFEO_TARGET" \
    -DHPIPM_TARGET="$HPIPM_TARGET" \
    -DCMAKE_INSTALL_PREFIX="$ACADOS_SRC" \
    -DCMAKE_INSTALL_RPATH='$ORIGIN' \
    ${EXTRA_CMAKE_ARGS:-} ) > "$LOG_DIR/cmake.log" 2>&1 || show_log_and_die "$LOG_DIR/cmake.log" "cmake configure failed"
log "make -j$JOBS install -> log $LOG_DIR/make.log"
( cd "$BUILD_DIR" && make -j"$JOBS" install ) > "$LOG_DIR/make.log" 2>&1 || show_log_and_die "$LOG_DIR/make.log" "make failed"
log "acados built and installed in $(( $(date +%s) - tb )) s"
for f in libacados.so libhpipm.so libblasfeo.so link_libs.json; do
    [ -e "$ACADOS_SRC/lib/$f" ] || die "expected $ACADOS_SRC/lib/$f after install"
done
if [ -n "${ACADOS_COMMIT:-}" ] && [ ! -d "$ACADOS_SRC/.git" ]; then
    echo "$ACADOS_COMMIT" > "$ACADOS_SRC/lib/git_commit_hash"
fi

# ---------------------------------------------------------------- 4. venv
if [ -x "$VENV_DIR/bin/python" ]; then log "reusing venv $VENV_DIR"
else log "creating venv $VENV_DIR with $PYTHON ($("$PYTHON" --version 2>&1))"
     "$PYTHON" -m venv "$VENV_DIR" || die "venv creation failed"; fi
VPY="$VENV_DIR/bin/python"
log "pip install numpy $CASADI_SPEC pytera + acados_template (editable) -> log $LOG_DIR/pip.log"
{ "$VPY" -m pip install --upgrade pip &&
  "$VPY" -m pip install numpy "$CASADI_SPEC" pytera &&
  "$VPY" -m pip install -e "$ACADOS_SRC/interfaces/acados_template"; } > "$LOG_DIR/pip.log" 2>&1 \
  || show_log_and_die "$LOG_DIR/pip.log" "pip install failed"

# ---------------------------------------------------------------- 5. offline renderer
# acados_template runs  $TERA_PATH or $ACADOS_SOURCE_DIR/bin/t_renderer  GLOB TEMPLATE JSON OUT
# and first checks '--version' (>= 0.2.1). Install acados_tera_renderer.py there with this venv's python
# as interpreter, so the normal code path never tries to download t_renderer.
mkdir -p "$ACADOS_SRC/bin"
{ echo "#!$VPY"; tail -n +2 "$TERA_RENDERER_PY"; } > "$ACADOS_SRC/bin/t_renderer"
chmod 755 "$ACADOS_SRC/bin/t_renderer"
log "installed offline renderer: $ACADOS_SRC/bin/t_renderer ($("$ACADOS_SRC/bin/t_renderer" --version))"

# env helper + activate hook
cat > "$VENV_DIR/acados_env.sh" <<EOF
# source this (also done by $VENV_DIR/bin/activate)
export ACADOS_SOURCE_DIR="$ACADOS_SRC"
export LD_LIBRARY_PATH="$ACADOS_SRC/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
EOF
grep -q acados_env.sh "$VENV_DIR/bin/activate" || echo ". \"$VENV_DIR/acados_env.sh\"" >> "$VENV_DIR/bin/activate"

# ---------------------------------------------------------------- 6. quick check
log "checking the installation"
ACADOS_SOURCE_DIR="$ACADOS_SRC" "$VPY" - <<'EOF' || die "post-install check failed"
import os, tempfile, json, subprocess
import casadi, numpy, pytera, acados_template
from acados_template.utils import get_tera
tp = get_tera()                      # must find the offline renderer, no download
assert tp == os.path.join(os.environ["ACADOS_SOURCE_DIR"], "bin", "t_renderer"), tp
with tempfile.TemporaryDirectory() as d:
    os.makedirs(os.path.join(d, "tpl"))
    open(os.path.join(d, "tpl", "a.in.c"), "w").write('{% if (x > 1 or y) and z == "q" %}int n = {{ n }};{% endif %}')
    json.dump({"x": 2, "y": False, "z": "q", "n": 20}, open(os.path.join(d, "c.json"), "w"))
    subprocess.run([tp, os.path.join(d, "tpl", "**", "*"), "a.in.c", os.path.join(d, "c.json"), os.path.join(d, "a.c")], check=True)
    assert open(os.path.join(d, "a.c")).read() == "int n = 20;"
print(f"  casadi {casadi.__version__}, numpy {numpy.__version__}, acados_template at {os.path.dirname(acados_template.__file__)}")
print(f"  renderer {tp}: OK")
EOF
log "done in $(( $(date +%s) - T0 )) s"
cat <<EOF

acados:  $ACADOS_SRC   (lib/, include/, bin/t_renderer)
venv:    $VENV_DIR
Use:     source $VENV_DIR/bin/activate      # sets ACADOS_SOURCE_DIR and LD_LIBRARY_PATH
   or:   ACADOS_SOURCE_DIR=$ACADOS_SRC $VPY your_script.py
EOF
