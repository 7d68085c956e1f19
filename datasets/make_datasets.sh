#!/usr/bin/env bash
# Regenerates the shipped datasets (run from the repository root with spfinger installed).
# Every set comes from the simulated finger's default truth (seed 2026), which is written
# once to datasets/truth/ and never read by the calibration.
set -euo pipefail
cd "$(dirname "$0")/.."
S=${SPFINGER:-spfinger}
$S simulate --kind 3d --poses 60 --seed 1 --approach both \
    --truth-out datasets/truth/default_truth.json --out datasets/static_3d.csv
$S simulate --kind 3d --poses 200 --seed 4 --approach below \
    --out datasets/static_3d_validation.csv
$S simulate --kind flexion --poses 80 --seed 2 --approach below \
    --out datasets/flexion_static.csv
$S simulate --kind abduction --poses 80 --seed 3 --approach below \
    --out datasets/abduction_static.csv
$S simulate --kind trajectory --path square --plane flexion --planner paper --seed 5 \
    --out datasets/flexion_square_trajectory.csv
