#!/bin/sh
# Side-by-side with FMM3D on identical points: compare_fmm3d.sh GEOMETRY N "3 6 9"
# Needs /tmp/peers-venv (see ../shared/peers/README.md) and the example binary:
#   CARGO_TARGET_DIR=/tmp/target-fmm cargo build --release -p leuko-fmm --example leuko_fmm
set -e
G=${1:-cube}; N=${2:-1e5}; DIGITS=${3:-"3 6"}
PEERS=${PEERS:-/work/shared/peers}; PY=${PY:-/tmp/peers-venv/bin/python}
BIN=${BIN:-/tmp/target-fmm/release/examples/leuko_fmm}
D=/tmp/pts-$G-$N
[ -f $D/sources.npy ] || $PY $PEERS/make_points.py --geometry $G --n $N --seed 0 --out $D
HERE=$(dirname "$0")
for d in $DIGITS; do
  echo "ours   $G N=$N digits=$d: $($BIN --kernel stokeslet --sources $D/sources.npy --strengths $D/stokeslet.npy --digits $d --out $D/u_ours_$d.npy) $($PY $HERE/rel_err.py $D/sources.npy $D/u_ours_$d.npy --stokeslet $D/stokeslet.npy)"
  echo "fmm3d  $G N=$N eps=1e-$d: $(OMP_NUM_THREADS=2 $PY $PEERS/fmm3d_peer.py --sources $D/sources.npy --stokeslet $D/stokeslet.npy --eps 1e-$d)"
done
