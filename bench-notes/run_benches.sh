#!/usr/bin/env bash
# Runs every quick benchmark and the profiling probes once into DIR, for BENCHMARKS.md's
# "Latest figures" (run it three times back to back on an idle machine and give ranges).
# Usage: bench-notes/run_benches.sh DIR   (after `cargo build --release --workspace --bins --examples`)
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: run_benches.sh DIR}
mkdir -p "$out"
bin=target/release/nimbus
ex=target/release/examples
uptime > "$out/uptime.start"
for area in automaton density phase light render; do
  $bin bench $area --quick --out "$out/csv-$area" > "$out/$area.txt" 2>&1
done
$bin bench path --out "$out/csv-path" > "$out/path.txt" 2>&1
$bin bench scenes --quick --out "$out/csv-scenes" > "$out/scenes.txt" 2>&1
$bin bench scenes --quick --light escape --out "$out/csv-scenes-escape" > "$out/scenes-escape.txt" 2>&1
$bin bench pareto --quick --out "${PARETO_OUT:-$out/csv-pareto}" > "$out/pareto.txt" 2>&1
{
  for probe in "mfs 128 60 sky=none" "mfs 256 30 sky=none" "mfs 256 10" "escape 128 30" "escape 64 80"; do
    echo "== light_prof $probe"; $ex/light_prof $probe 2>&1
  done
  for kind in single large; do
    for env in LIGHT_ONLY LIT_ONLY BLEND_ONLY DENSITY_ONLY; do
      echo "== $env=1 table2_render 256 10 $kind"; env $env=1 $ex/table2_render 256 10 $kind 2>&1
    done
    echo "== table2_render 256 10 $kind"; $ex/table2_render 256 10 $kind 2>&1
  done
} > "$out/probes.log"
uptime > "$out/uptime.end"
# A benchmark that stopped on an error must not go unnoticed (session 8's render run did).
if grep -l "^error" "$out"/*.txt "$out/probes.log" 2>/dev/null; then
  echo "run_benches: the files above hold errors" >&2
  exit 1
fi
