#!/bin/sh
# Long fuzzing run: the property targets of tests/fuzz with many more cases
# than CI runs.
#
#   tests/fuzz/long.sh [CASES] [SEED]
#
# CASES per target (default 100000); SEED fixes the random stream (default:
# a new random seed each run, printed first, so a finding can be replayed by
# passing the same CASES and SEED). A failing target prints its minimal input.
set -eu
cases=${1:-100000}
seed=${2:-$(od -An -N8 -tu8 /dev/urandom | tr -d ' ')}
cd "$(dirname "$0")/../.."
echo "fuzz: $cases cases per target, seed $seed"
PROPTEST_CASES=$cases PROPTEST_RNG_SEED=$seed \
    cargo test --release --locked reliability::fuzz -- --test-threads="${FUZZ_THREADS:-2}"
