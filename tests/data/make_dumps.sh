#!/bin/sh
# Regenerate the LIGGGHTS dump fixtures of tests/test_dump.py (needs liggghts and mpirun).
#   liggghts/np1/: 1 rank, one binary file per frame (dump_*.bin), text with %g (the default)
#   liggghts/np2/: 2 ranks, all frames in all.bin (2 chunks per frame), text with %.17g
# Frames at timesteps 0 (no atoms yet: insert/pack inserts on step 1), 100 and 200.
set -eu
run() { "$@" > run.out 2>&1 || { tail -20 run.out >&2; exit 1; }; }
here=$(cd "$(dirname "$0")" && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cp "$here/in.dumps" "$work/"
cd "$work"
mkdir np1 np2
run liggghts -log none -var out np1 -var bin 'dump_*.bin' -in in.dumps 
run mpirun --allow-run-as-root -np 2 liggghts -log none -var out np2 -var bin all.bin \
    -var exact 1 -in in.dumps
rm -rf "$here/liggghts"
mkdir -p "$here/liggghts"
cp -r np1 np2 "$here/liggghts/"
ls -l "$here/liggghts/np1" "$here/liggghts/np2"
