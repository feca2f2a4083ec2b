# CPU recipe, stage 3 of the shipped DHC checkpoint: dhc-small-dqfd.yaml plus one DAgger actor
# (dagger_actors: 1). The DAgger actor plays the policy greedily on the expert's settings (up
# to 16 agents on 40 x 40) and labels every state it reaches with the PIBT expert's action, so
# that the large-margin term also covers the deadlocks the policy gets itself into (the
# expert's own episodes never enter them). Resume a finished dhc-small-dqfd run with it:
#   python -m sigma.train --config sigma/train/recipes/dhc-small-dagger.yaml --out RUN --resume
# The checkpoint shipped before stage 4 resumed the dhc-small-dqfd run's training checkpoint at 9114 updates
# and ran to 17000 (benchmarks/training/dhc-small-dagger/).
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
demo_settings: [[4, 10], [8, 20], [16, 20], [8, 40], [16, 40], [12, 30]]
start_agents: 3
max_agents: 16
start_size: 10
max_size: 40
total_updates: 17000
checkpoint_every: 500
eval_every: 1000
eval_episodes: 20
eval_setting: [8, 20]
log_every_s: 60
dagger_actors: 1
