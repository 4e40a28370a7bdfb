#!/usr/bin/env bash
# Coverage-guided fuzzing of the generated C API (issue 17): generates the panda_sphere_k5 solver
# with a short horizon (N = 4 by default: the same node functions and C runtime as the committed
# generated/panda_sphere_k5, only the loop lengths differ) into the output directory, builds
# tests/c/api_libfuzzer.c against it with clang -fsanitize=fuzzer,address,undefined and runs
# libFuzzer on a working copy of tests/c/fuzz_corpus (new inputs land there, the committed corpus
# is not touched). Prints executions, coverage and findings; a finding is a crash-* file in the
# output directory: replay it with `BUILD/api_libfuzzer FILE`, fix, and copy it into
# tests/c/fuzz_corpus.
#
# usage: scripts/fuzz_c_api.sh [-t SECONDS | -r RUNS] [-n N] [-o DIR] [-b OBJDIR] [-- LIBFUZZER_FLAGS...]
#   -t SECONDS  total time (libFuzzer -max_total_time), default 600
#   -r RUNS     number of executions instead (-runs)
#   -n N        the fuzzed solver's horizon, default 4 (20: the committed solver's)
#   -o DIR      build and output directory, default out/fuzz_c_api
#   -b OBJDIR   take the CasADi function objects from a make build (OBJDIR/panda_sphere_k5_*.o)
# Needs clang with libFuzzer (Debian: apt-get install clang) and csqp's Python environment to
# generate the solver ($PYTHON, default the repository's .venv/bin/python, else python3).
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
limit=(-max_total_time=600)
horizon=4
out="$repo/out/fuzz_c_api"
objects=""
while getopts "t:r:n:o:b:" option; do
    case $option in
    t) limit=(-max_total_time="$OPTARG") ;;
    r) limit=(-runs="$OPTARG") ;;
    n) horizon=$OPTARG ;;
    o) out=$OPTARG ;;
    b) objects=$OPTARG ;;
    *) sed -n '2,18p' "$0" >&2; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
[[ ${1:-} == -- ]] && shift
command -v clang >/dev/null || { echo "clang not found (Debian: apt-get install clang)" >&2; exit 2; }
python=${PYTHON:-$repo/.venv/bin/python}
[[ -x $python ]] || python=python3

generated="$out/panda_sphere_k5_n$horizon"
mkdir -p "$out/objects" "$out/corpus" "$out/findings"
# The committed solver's name, so that the harness (written against panda_sphere_k5.h) and the
# CasADi objects of a make build (-b) serve any horizon. Generated each run into a scratch copy;
# only changed files are copied over, so that unchanged objects are not rebuilt.
rm -rf "$generated.new"
PYTHONPATH="$repo${PYTHONPATH:+:$PYTHONPATH}" "$python" - "$horizon" "$generated.new" <<'EOF'
import dataclasses
import sys

from codegen.generate import generate
from csqp.scenario import load

scenario = load("panda_sphere")
generate(dataclasses.replace(scenario, ocp=dataclasses.replace(scenario.ocp, N=int(sys.argv[1]))), 5, sys.argv[2], "panda_sphere_k5")
EOF
mkdir -p "$generated"
for file in "$generated.new"/*; do
    cmp -s "$file" "$generated/${file##*/}" || cp "$file" "$generated/"
done
rm -rf "$generated.new"
# The CasADi functions: straight-line code, optimised, not instrumented. The numeric kernels
# (dense, ocp_qp): -O2 with the sanitizers and edge counters but no comparison tracing, which
# made each execution 5x slower, nor UBSan's alignment and pointer-overflow checks, which made
# it 1.8x slower (their pointers all point into one aligned workspace); the API and SQP logic get
# libFuzzer's and UBSan's full instrumentation. The SQP reads the harness's clock (fuzz_clock).
sanitize=(-g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all -Wall -Wextra -Werror)
if [[ -z $objects ]]; then
    objects="$out/objects"
    for source in "$generated"/panda_sphere_k5_*.c; do
        object="$objects/$(basename "${source%.c}").o"
        [[ $object -nt $source ]] || clang -std=c99 -O2 -ffp-contract=fast -w -c "$source" -o "$object" &
    done
fi
for kernel in dense ocp_qp; do
    clang -std=c99 -O2 "${sanitize[@]}" -fno-sanitize=alignment,pointer-overflow \
        -fsanitize-coverage=inline-8bit-counters,pc-table -I "$generated" \
        -c "$generated/$kernel.c" -o "$out/$kernel.o" &
done
wait
clang -std=c99 -O1 "${sanitize[@]}" -fsanitize=fuzzer -DCSQP_CLOCK_HOOK=fuzz_clock -I "$generated" -Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc \
    -o "$out/api_libfuzzer" "$repo/tests/c/api_libfuzzer.c" "$generated"/{panda_sphere_k5,sqp}.c \
    "$out/dense.o" "$out/ocp_qp.o" "$objects"/panda_sphere_k5_*.o -lm
cp -n "$repo"/tests/c/fuzz_corpus/* "$out/corpus/"

log="$out/fuzz.log"
echo "fuzzing into $out (log $log)"
set +e
"$out/api_libfuzzer" "${limit[@]}" -max_len=512 -timeout=30 -print_final_stats=1 \
    -artifact_prefix="$out/findings/" "$@" "$out/corpus" 2>&1 | tee "$log" | grep -E "^#[0-9]+[[:space:]]+(pulse|DONE)" | tail -n 3
status=${PIPESTATUS[0]}
set -e
echo "executions: $(grep -oE '^stat::number_of_executed_units: *[0-9]+' "$log" | grep -oE '[0-9]+$')"
echo "coverage (edges) and features: $(grep -E '^#[0-9]+' "$log" | tail -n 1 | grep -oE 'cov: [0-9]+ ft: [0-9]+')"
echo "corpus: $(ls "$out/corpus" | wc -l) inputs"
# crash-, leak-, timeout-, oom-: findings; slow-unit- (over 10 s, -report_slow_units): listed, not failed
findings=$(ls "$out/findings" | grep -vc '^slow-unit-' || true)
echo "findings: $findings"
ls "$out/findings" | sed "s|^|  $out/findings/|"
exit $((status != 0 || findings != 0))
