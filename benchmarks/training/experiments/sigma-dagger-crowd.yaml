# Experiment (2026-12-12, fifth session; not shipped unless BENCHMARKS.md says so): the shipped
# SIGMA stage 3 (sigma/train/recipes/sigma-small-dagger.yaml) continued with DAgger and the expert on
# crowded settings too (24 and 32 agents on 40 x 40), where the 17000-update checkpoint still
# deadlocks. SIGMA and DHC get the same recipe and budget (6000 more updates), side by side on
# the 2 cores. Copy the 17000-update training checkpoint of the sigma-small-dagger run into the
# output folder and resume:
#   python -m sigma.train --config benchmarks/training/experiments/sigma-dagger-crowd.yaml \
#       --backend inline --out runs/sigma-dagger-crowd --resume
preset: small
variant: sigma
seq_len: 8
batch_size: 32
lr: 0.0005
target_update_every: 1000
train_all_agents: true
burn_in_no_grad: true
train_precision: bfloat16
num_actors: 1
epsilon_base: 0.2
demo_actors: 1
learning_starts: 2000
replay_transitions: 400000
max_episode_steps: 256
pretrain_updates: 4000
pretrain_episodes: 480
pretrain_settings: [[4, 10], [8, 20], [16, 20], [8, 40], [16, 40], [12, 30]]
demo_settings: [[4, 10], [8, 20], [16, 20], [8, 40], [16, 40], [12, 30], [24, 40], [32, 40]]
start_agents: 3
max_agents: 32
start_size: 10
max_size: 40
total_updates: 23000
checkpoint_every: 500
eval_every: 1000
eval_episodes: 20
eval_setting: [8, 20]
log_every_s: 60
dagger_actors: 1
