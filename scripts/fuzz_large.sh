#!/bin/sh
# The fuzz suite at its larger size (2020 cases), niced, as two runs side by side; prints the
# summed counts per category and outcome (the table in docs/fuzzing.md). Exit 1 if a case failed.
cd "$(dirname "$0")/.." || exit 2
python=${PYTHON:-.venv/bin/python}
dir=$(mktemp -d)
FUZZ_REPORT=$dir/a.json FUZZ_CASES_SCENE=700 FUZZ_CASES_PROTOCOL=700 \
    nice "$python" -m pytest tests/test_fuzz.py -q -p no:cacheprovider -k "scenes or protocols or hostile" > "$dir/a.log" 2>&1 &
first=$!
FUZZ_REPORT=$dir/b.json FUZZ_CASES_DATABASE=500 FUZZ_CASES_TRIALS_CSV=100 \
    nice "$python" -m pytest tests/test_fuzz.py -q -p no:cacheprovider -k "databases or csvs" > "$dir/b.log" 2>&1 &
second=$!
wait $first; a=$?
wait $second; b=$?
tail -n 3 "$dir/a.log" "$dir/b.log"
"$python" tests/fuzz_harness.py "$dir/a.json" "$dir/b.json"
[ $a -eq 0 ] && [ $b -eq 0 ]
