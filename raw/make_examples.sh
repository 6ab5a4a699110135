#!/usr/bin/env bash
# Regenerates every capture in raw/ and raw/follow/ (and their .truth.parquet / .truth.json) with
# `walklib synth`. Deterministic: the same code gives byte-identical captures (gzip mtime 0, seeded noise);
# the truth files differ only in their provenance code_version when the code's commit differs.
# Usage: raw/make_examples.sh            (from anywhere; uses .venv/bin/walklib unless WALKLIB is set)
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p raw/follow
WALKLIB=${WALKLIB:-.venv/bin/walklib}
synth() { "$WALKLIB" synth "$@"; }

# --- library captures (raw/*.csv.gz): make build-library turns each into a robot walking sample --------
# the paper's two follow subjects (480 Hz, as the paper): 200 mm strides in 7.20 s and 8.18 s
synth -o raw/p175_paper.csv.gz --height-m 1.75 --speed-mps 0.027778 --step-length-m 0.2 --rate-hz 480 --seed 175 --occlusion low
synth -o raw/p178_paper.csv.gz --height-m 1.78 --speed-mps 0.024450 --step-length-m 0.2 --rate-hz 480 --seed 178 --occlusion low
# slow walkers whose robot speeds (x ~0.7 by Froude) span the robot's 0.03-0.2 m/s
synth -o raw/p165_v003.csv.gz --height-m 1.65 --speed-mps 0.03 --rate-hz 120 --seed 1 --occlusion low
synth -o raw/p160_v005.csv.gz --height-m 1.60 --speed-mps 0.05 --rate-hz 120 --seed 2 --occlusion low --first-swing l
synth -o raw/p168_v008.csv.gz --height-m 1.68 --speed-mps 0.08 --rate-hz 120 --seed 3 --occlusion medium --heading-deg 30
synth -o raw/p182_v012.csv.gz --height-m 1.82 --speed-mps 0.12 --rate-hz 120 --seed 4 --occlusion low
synth -o raw/p155_v016.csv.gz --height-m 1.55 --speed-mps 0.16 --rate-hz 120 --seed 5 --occlusion none --first-swing l
synth -o raw/p190_v022.csv.gz --height-m 1.90 --speed-mps 0.22 --rate-hz 120 --seed 6 --occlusion low --heading-deg -60
synth -o raw/p172_v028.csv.gz --height-m 1.72 --speed-mps 0.28 --rate-hz 120 --seed 7 --occlusion high
synth -o raw/p185_v018.csv.gz --height-m 1.85 --speed-mps 0.18 --rate-hz 120 --seed 10 --occlusion low
synth -o raw/p176_v032.csv.gz --height-m 1.76 --speed-mps 0.32 --rate-hz 120 --seed 11 --occlusion medium --first-swing l
# filling the speed gaps the follow trials walk through (robot speeds 0.021-0.202 m/s; the paper's 0.024-0.028 m/s
# needed samples within ~10 %: with the nearest 0.018 and 0.032 m/s the robot alternated and ran 50-70 mm off).
# Seeds/heights chosen among candidates that pass verify: p166_v060, p171_v100, p179_v068, p181_v048 and
# p167_v062, p179_v041 (same command style) put the CoP on a foot edge at a lift-off of an accelerating step (README).
synth -o raw/p170_v036.csv.gz --height-m 1.70 --speed-mps 0.036 --rate-hz 120 --seed 21 --occlusion low
synth -o raw/p173_v039.csv.gz --height-m 1.73 --speed-mps 0.039 --rate-hz 120 --seed 47 --occlusion low
synth -o raw/p177_v040.csv.gz --height-m 1.77 --speed-mps 0.040 --rate-hz 120 --seed 22 --occlusion low --first-swing l
synth -o raw/p176_v042.csv.gz --height-m 1.76 --speed-mps 0.042 --rate-hz 120 --seed 31 --occlusion low
synth -o raw/p163_v044.csv.gz --height-m 1.63 --speed-mps 0.044 --rate-hz 120 --seed 23 --occlusion low
synth -o raw/p184_v058.csv.gz --height-m 1.84 --speed-mps 0.058 --rate-hz 120 --seed 44 --occlusion low
synth -o raw/p180_v070.csv.gz --height-m 1.80 --speed-mps 0.070 --rate-hz 120 --seed 42 --occlusion low
synth -o raw/p174_v053.csv.gz --height-m 1.74 --speed-mps 0.053 --rate-hz 120 --seed 25 --occlusion low
synth -o raw/p172_v085.csv.gz --height-m 1.72 --speed-mps 0.085 --rate-hz 120 --seed 32 --occlusion low --first-swing l
synth -o raw/p169_v105.csv.gz --height-m 1.69 --speed-mps 0.105 --rate-hz 120 --seed 43 --occlusion low
synth -o raw/p186_v150.csv.gz --height-m 1.86 --speed-mps 0.150 --rate-hz 120 --seed 29 --occlusion low
synth -o raw/p166_v027.csv.gz --height-m 1.66 --speed-mps 0.27 --rate-hz 120 --seed 46 --occlusion low --first-swing l
synth -o raw/p178_v030.csv.gz --height-m 1.78 --speed-mps 0.30 --rate-hz 120 --seed 45 --occlusion low
synth -o raw/p169_v250.csv.gz --height-m 1.69 --speed-mps 0.250 --rate-hz 120 --seed 30 --occlusion low --first-swing l
# normal walking
synth -o raw/p180_v110.csv.gz --height-m 1.80 --speed-mps 1.10 --rate-hz 240 --seed 8 --occlusion low
synth -o raw/p158_v130.csv.gz --height-m 1.58 --speed-mps 1.30 --rate-hz 240 --seed 9 --occlusion medium --heading-deg 120

# --- follow captures (raw/follow/): make follow streams each to the simulated robot -----------------------
# the paper's follow trials: 1.75 m, 200 mm, 7.20 s (~100 m/h); 1.78 m, 200 mm, 8.18 s (~88 m/h). These are the
# library's own p175_paper / p178_paper captures (symbolic links), as in the paper, where the followed men were
# also sampled into the library; it keeps raw/ small (the 480 Hz paper captures are ~4.5 MB each).
for t in p175_paper p178_paper; do
  for ext in csv.gz truth.parquet truth.json; do ln -sfn "../$t.$ext" "raw/follow/$t.$ext"; done
done
# speed changes inside the robot's range: slow, faster, slow, stop
synth -o raw/follow/p175_speedchange.csv.gz --height-m 1.75 --speed-mps 0.05 --speed-profile "16:0.15,28:0.05,48:0" --rate-hz 120 --seed 2175 --occlusion low
synth -o raw/follow/p168_speedchange.csv.gz --height-m 1.68 --speed-mps 0.06 --speed-profile "14:0.18,28:0.08,42:0" --rate-hz 120 --seed 2168 --occlusion low --heading-deg 45
# where the paper never went: a person at about 0.2 m/s, near the top of the library's range
# (60 s: the robot needs ~10 s to measure the first cycle, squat and accelerate before it follows)
synth -o raw/follow/p180_v020.csv.gz --height-m 1.80 --speed-mps 0.20 --duration-s 60 --rate-hz 240 --seed 2180 --occlusion low
