# CPU recipe, stage 4 of the shipped DHC checkpoint: dhc-small-dagger.yaml with the DAgger and
# expert actors also on crowded settings (24 and 32 agents on 40 x 40; max_agents: 32), where the
# stage-3 checkpoint still deadlocks. Resume a finished dhc-small-dagger run (17000 updates) with it:
#   python -m sigma.train --config sigma/train/recipes/dhc-small-crowd.yaml --out RUN --resume
# The shipped checkpoint is this run's policy at 22000 updates (benchmarks/training/dhc-small-crowd/).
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
demo_settings: [[4, 10], [8, 20], [16, 20], [8, 40], [16, 40], [12, 30], [24, 40], [32, 40]]
start_agents: 3
max_agents: 32
start_size: 10
max_size: 40
total_updates: 22000
checkpoint_every: 500
eval_every: 1000
eval_episodes: 20
eval_setting: [8, 20]
log_every_s: 60
dagger_actors: 1
