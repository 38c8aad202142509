#!/usr/bin/env bash
# The LeRobot ACT baseline on one suite (issue 25), resumable: every step skips what is done.
#   1. the suite's chunked dataset exported in LeRobot's LIBERO layout (so lerobot-eval can run the checkpoint too)
#   2. lerobot-train, ACT from scratch at the size benchmarks/results/lerobot_act_cost.md chose, one thread;
#      a killed run resumes from its last checkpoint (LeRobot's resume is sample-exact)
#   3. vla4d-model eval of the last checkpoint: the same benchmark init states and protocol as the VLA-4D model
# Usage: scripts/lerobot_act_baseline.sh VENV CHUNKED_DATASET OUT SUITE EPISODES_PER_TASK STEPS [EVAL_ARGS]
set -euo pipefail
venv=$1 data=$2 out=$3 suite=$4 episodes=$5 steps=$6 eval_args=${7:-}
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 OMP_NUM_THREADS=1
libero="${data%_chunked}_libero"
test -f "$libero/meta/info.json" || "$venv/bin/vla4d" export "$data" --layout lerobot-libero --out "$libero"
last="$out/train/checkpoints/last"
done_steps=0
if [ -f "$last/training_state/training_step.json" ]; then
  done_steps=$("$venv/bin/python" -c "import json,sys; print(json.load(open(sys.argv[1]))['step'])" \
    "$last/training_state/training_step.json")
fi
if [ "$done_steps" -eq 0 ]; then
  rm -rf "$out/train"  # a run killed before its first checkpoint
  "$venv/bin/lerobot-train" --dataset.root="$libero" --dataset.repo_id=vla4d/libero --policy.type=act \
    --policy.device=cpu --policy.pretrained_backbone_weights=null --policy.push_to_hub=false \
    --policy.dim_model=256 --policy.dim_feedforward=1024 --policy.n_encoder_layers=2 --policy.n_decoder_layers=1 \
    --policy.chunk_size=20 --policy.n_action_steps=20 \
    --policy.input_features="$("$venv/bin/vla4d" lerobot-features "$libero")" \
    --steps="$steps" --batch_size=8 --num_workers=0 --save_freq=1000 --log_freq=100 --seed=0 \
    --output_dir="$out/train" --wandb.enable=false
elif [ "$done_steps" -lt "$steps" ]; then
  "$venv/bin/lerobot-train" --resume=true --config_path="$last/pretrained_model/train_config.json"
fi
"$venv/bin/vla4d-model" eval "$last/pretrained_model" --suite "$suite" --episodes "$episodes" --workers 0 \
  --video 1 --out "$out/eval" $eval_args
