#!/bin/sh
# The fuzz suite's full set over merge, station databases, check, export and tune --write (342
# cases: 300 generated, the 42 hand-written), niced; prints the counts per category and outcome
# (the table in docs/fuzzing.md). Exit 1 if a case failed.
cd "$(dirname "$0")/.." || exit 2
python=${PYTHON:-.venv/bin/python}
dir=$(mktemp -d)
FUZZ_FULL=1 FUZZ_REPORT=$dir/surfaces.json FUZZ_CASES_MERGE=80 FUZZ_CASES_STATIONS=60 FUZZ_CASES_CHECK=80 \
    FUZZ_CASES_EXPORT=50 FUZZ_CASES_TUNE_WRITE=30 \
    nice "$python" -m pytest tests/test_fuzz.py -q -p no:cacheprovider \
    -k "merges or stations or checks or exports or tune_writes or surface" > "$dir/surfaces.log" 2>&1
code=$?
tail -n 3 "$dir/surfaces.log"
"$python" tests/fuzz_harness.py "$dir/surfaces.json"
[ $code -eq 0 ]
