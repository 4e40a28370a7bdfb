#!/usr/bin/env bash
# Coverage-guided fuzzing of the generated C API (issue 17): builds tests/c/api_libfuzzer.c with
# clang -fsanitize=fuzzer,address,undefined against generated/panda_sphere_k5 and runs libFuzzer
# on a working copy of tests/c/fuzz_corpus (new inputs land there, the committed corpus is not
# touched). Prints executions, coverage and findings; a finding is a crash-* file in the output
# directory: replay it with `BUILD/api_libfuzzer FILE`, fix, and copy it into tests/c/fuzz_corpus.
#
# usage: scripts/fuzz_c_api.sh [-t SECONDS | -r RUNS] [-o DIR] [-b OBJDIR] [-- LIBFUZZER_FLAGS...]
#   -t SECONDS  total time (libFuzzer -max_total_time), default 600
#   -r RUNS     number of executions instead (-runs)
#   -o DIR      build and output directory, default out/fuzz_c_api
#   -b OBJDIR   take the CasADi function objects from a make build (OBJDIR/panda_sphere_k5_*.o)
# Needs clang with libFuzzer (Debian: apt-get install clang).
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
limit=(-max_total_time=600)
out="$repo/out/fuzz_c_api"
objects=""
while getopts "t:r:o:b:" option; do
    case $option in
    t) limit=(-max_total_time="$OPTARG") ;;
    r) limit=(-runs="$OPTARG") ;;
    o) out=$OPTARG ;;
    b) objects=$OPTARG ;;
    *) sed -n '2,15p' "$0" >&2; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
[[ ${1:-} == -- ]] && shift
command -v clang >/dev/null || { echo "clang not found (Debian: apt-get install clang)" >&2; exit 2; }

generated="$repo/generated/panda_sphere_k5"
mkdir -p "$out/objects" "$out/corpus" "$out/findings"
# The CasADi functions: straight-line code, optimised, not instrumented. The numeric kernels
# (dense, ocp_qp): -O2 with the sanitizers and edge counters but no comparison tracing, which
# made each execution 5x slower; the API and SQP logic get libFuzzer's full instrumentation.
sanitize=(-g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all -Wall -Wextra -Werror)
if [[ -z $objects ]]; then
    objects="$out/objects"
    for source in "$generated"/panda_sphere_k5_*.c; do
        object="$objects/$(basename "${source%.c}").o"
        [[ $object -nt $source ]] || clang -std=c99 -O2 -ffp-contract=fast -w -c "$source" -o "$object" &
    done
fi
for kernel in dense ocp_qp; do
    clang -std=c99 -O2 "${sanitize[@]}" -fsanitize-coverage=inline-8bit-counters,pc-table -I "$generated" \
        -c "$generated/$kernel.c" -o "$out/$kernel.o" &
done
wait
clang -std=c99 -O1 "${sanitize[@]}" -fsanitize=fuzzer -I "$generated" -Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc \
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
