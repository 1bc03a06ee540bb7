#!/usr/bin/env bash
# Fuzz the beacon decoder and verifier with atheris (coverage-guided, libFuzzer).
#
#   scripts/fuzz.sh short          # about 10 s, used by the test suite (tests/protocol/test_fuzz.py)
#   scripts/fuzz.sh long [SECONDS] # default 600 s, used by `make fuzz`
#
# The corpus starts from the golden vectors (tests/golden/*.hex) and grows in
# out/fuzz/corpus; crashes land in out/fuzz/ as crash-*, leak-*, timeout-*, oom-*.
# The last lines give the executions and the findings of this run.
set -euo pipefail
cd "$(dirname "$0")/.."

mode="${1:-short}"
case "$mode" in
  short) budget=(-max_total_time=10) ;;
  long) budget=(-max_total_time="${2:-600}") ;;
  *) echo "usage: $0 short|long [seconds]" >&2; exit 2 ;;
esac

py=.venv/bin/python
[ -x "$py" ] || py=python3
if ! "$py" -c "import atheris" 2>/dev/null; then
  echo "fuzz: atheris is not installed for $py (it is in the dev extra on Linux x86_64: make install)" >&2
  exit 3
fi

out=out/fuzz
corpus="$out/corpus"
mkdir -p "$corpus"
for f in tests/golden/*.hex; do
  "$py" -c "import sys,pathlib; sys.stdout.buffer.write(bytes.fromhex(pathlib.Path(sys.argv[1]).read_text().strip()))" "$f" >"$corpus/golden-$(basename "$f" .hex)"
done
# Seeds for the `decode --input` path: a hex listing and a radio log of the golden frames.
"$py" - "$corpus" <<'EOF'
import json, pathlib, sys
golden = pathlib.Path("tests/golden")
v = json.loads((golden / "vectors.json").read_text())
names = ("certificate", "beacon_secured", "marker", "revocation", "geometry", "beacon_compact")
out = pathlib.Path(sys.argv[1])
(out / "golden-listing").write_text("# golden\n" + "\n".join(v[n]["hex"] for n in names) + "\n")
at = v["beacon_secured"]["verify_at_ms"]
log = [{"t_ms": at, "rssi_dbm": -60.0, "hex": v[n]["hex"]} for n in names]
(out / "golden-radio-log").write_text("".join(json.dumps(r) + "\n" for r in log))
EOF
before=$(find "$out" -maxdepth 1 \( -name 'crash-*' -o -name 'leak-*' -o -name 'timeout-*' -o -name 'oom-*' \) | wc -l)

log="$out/fuzz-$mode.log"
set +e
"$py" fuzz/fuzz_protocol.py "$corpus" "${budget[@]}" -max_len=2048 -timeout=5 -rss_limit_mb=1024 \
  -artifact_prefix="$out/" -print_final_stats=1 >"$log" 2>&1
rc=$?
set -e
after=$(find "$out" -maxdepth 1 \( -name 'crash-*' -o -name 'leak-*' -o -name 'timeout-*' -o -name 'oom-*' \) | wc -l)
execs=$(grep -Eo 'stat::number_of_executed_units: *[0-9]+' "$log" | grep -Eo '[0-9]+$' | tail -1 || true)
[ -n "$execs" ] || execs=$(grep -Eo 'Done [0-9]+ runs' "$log" | grep -Eo '[0-9]+' | tail -1 || true)
tail -n 3 "$log"; echo
echo "fuzz: mode $mode, executions: ${execs:-0}, findings: $((after - before)), corpus: $(ls "$corpus" | wc -l) inputs, log: $log"
if [ "$rc" -ne 0 ] || [ "$((after - before))" -ne 0 ]; then
  echo "fuzz: FAILED (exit $rc); see $log and $out/" >&2
  exit 1
fi
