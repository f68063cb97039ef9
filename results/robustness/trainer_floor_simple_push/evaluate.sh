#!/bin/bash
# The recommended configuration's trainer at d = 0 (no perturbation) on simple_push: its clean floor. The three
# trainings are the command.txt of each folder (their models copied here); this evaluates them beside
# MADDPG and the recommended configuration trained at d = 0.1 and 0.25 of the frontier grid, clean and under PGD
# on the critic at d = 0.25, 500 episodes each, into eval.md / eval.json / eval.csv.
set -e
cd "$(dirname "$0")/../../.."
R=results/robustness/frontier_simple_push/runs/simple_push_v3
F=results/robustness/trainer_floor_simple_push
models=""
for s in 0 1 2; do
  models="$models rmarl:$F/simple_push_v3_$((s + 1))/simple_push_v3.zip maddpg:$R/maddpg_s$s/model.zip"
  models="$models rmarl:$R/rmarl-robust_decoded_low_lr_mostly_clean_d0.1_s$s/model.zip"
  models="$models rmarl:$R/rmarl-robust_decoded_low_lr_mostly_clean_d0.25_s$s/model.zip"
done
python -m sb3_rmarl.zoo evaluate --env simple_push_v3 --models $models --attacks none pgd-critic --radius 0.25 \
  -n 500 --no-progress --threads 1 --output $F/eval
