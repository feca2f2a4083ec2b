# CPU recipe, stage 5 of the DHC checkpoint: dhc-small-crowd.yaml (stage 4) with the DAgger and
# expert actors also on 48 and 64 agents at 40 x 40 (max_agents: 64), where the stage-4 checkpoint
# finishes no episode. Resume a finished dhc-small-crowd run (22000 updates) with it:
#   python -m sigma.train --config sigma/train/recipes/dhc-small-crowd64.yaml --out RUN --resume
# Trained to 24000 updates and not shipped (RESULTS.md; benchmarks/training/dhc-small-crowd64/).
preset: small
variant: dhc
seq_len: 8
batch_size: 32
lr: 0.0005
target_update_every: 1000
train_all_agents: true
burn_in_no_grad: true
train_precision: auto  # bfloat16 where the CPU has it natively, else float32
num_actors: 1
epsilon_base: 0.2
demo_actors: 1
learning_starts: 2000
replay_transitions: 400000
max_episode_steps: 256
pretrain_updates: 4000
pretrain_episodes: 480
pretrain_settings: [[4, 10], [8, 20], [16, 20], [8, 40], [16, 40], [12, 30]]
demo_settings: [[4, 10], [8, 20], [16, 20], [8, 40], [16, 40], [12, 30], [24, 40], [32, 40], [48, 40], [64, 40]]
start_agents: 3
max_agents: 64
start_size: 10
max_size: 40
total_updates: 26000
checkpoint_every: 500
eval_every: 1000
eval_episodes: 20
eval_setting: [8, 20]
log_every_s: 60
dagger_actors: 1
snapshot_every: 500
