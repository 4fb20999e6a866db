#!/bin/sh
# Side by side with FMM3D on identical points, in one run:
#   compare_fmm3d.sh GEOMETRY N "3 6 9" [KERNEL] [direct]
# GEOMETRY cube|spheres (../shared/peers/make_points.py), KERNEL stokeslet (default) or
# stresslet (the double layer, with the points' normals), "direct" adds our direct sum.
# Prints one JSON line per run (the chart's input: who, points, n, kernel, digits,
# evaluate_seconds, setup_seconds, rel_err), errors on the same 200 targets for both sides
# (rel_err.py uses the peer script's seed and direct sum).
# Needs: a Python with numpy and fmm3dpy (PEER_PY; the OpenMP build for 2-thread figures, see
# ../shared/peers/README.md), and the example binary:
#   cargo build --release -p leuko-fmm --example leuko_fmm
set -e
G=${1:-cube}; N=${2:-1e5}; DIGITS=${3:-"3 6"}; K=${4:-stokeslet}; DIRECT=${5:-}
HERE=$(cd "$(dirname "$0")" && pwd)
PEERS=${PEERS:-$HERE/../../../shared/peers}
PEER_PY=${PEER_PY:-/tmp/peers-venv/bin/python}
PY=${PY:-$PEER_PY}
BIN=${BIN:-${CARGO_TARGET_DIR:-$HERE/../../target}/release/examples/leuko_fmm}
THREADS=${THREADS:-2}
D=/tmp/pts-$G-$N
[ -f $D/sources.npy ] || $PY $PEERS/make_points.py --geometry $G --n $N --seed 0 --out $D >&2
if [ "$K" = stresslet ]; then
  OURS="--kernel stresslet --strengths $D/stresslet.npy --normals $D/normals.npy"
  CHECK="--stresslet $D/stresslet.npy --normals $D/normals.npy"
else
  OURS="--kernel stokeslet --strengths $D/stokeslet.npy"
  CHECK="--stokeslet $D/stokeslet.npy"
fi
# One JSON line from a run's JSON and the error JSON: jq-free (python merges them).
row() { $PY -c 'import json,sys; a=json.loads(sys.argv[1]); a.update(json.loads(sys.argv[2])); a.update(json.loads(sys.argv[3])); print(json.dumps(a))' "$1" "$2" "$3"; }
if [ "$DIRECT" = direct ]; then
  o=$(RAYON_NUM_THREADS=$THREADS $BIN $OURS --sources $D/sources.npy --direct --digits 6 --out $D/u_direct.npy)
  row "$o" "$($PY $HERE/rel_err.py $D/sources.npy $D/u_direct.npy $CHECK)" \
    "{\"who\":\"direct\",\"points\":\"$G\",\"n\":$(printf %.0f $N),\"digits\":null}"
fi
for d in $DIGITS; do
  o=$(RAYON_NUM_THREADS=$THREADS $BIN $OURS --sources $D/sources.npy --digits $d --out $D/u_ours_$d.npy)
  row "$o" "$($PY $HERE/rel_err.py $D/sources.npy $D/u_ours_$d.npy $CHECK)" \
    "{\"who\":\"leuko-fmm\",\"points\":\"$G\",\"n\":$(printf %.0f $N),\"digits\":$d}"
  o=$(OMP_NUM_THREADS=$THREADS $PEER_PY $PEERS/fmm3d_peer.py --sources $D/sources.npy \
    --$K $D/$K.npy $( [ "$K" = stresslet ] && echo --normals $D/normals.npy ) --eps 1e-$d)
  row "$o" "{}" "{\"who\":\"fmm3d-${THREADS}threads\",\"points\":\"$G\",\"n\":$(printf %.0f $N),\"kernel\":\"$K\",\"digits\":$d}"
done
