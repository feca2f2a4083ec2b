# CPU recipe, the ties stage of the shipped SIGMA checkpoint: the priority stage (sigma-small-prio.yaml) with
# set-valued labels. PIBT breaks ties between moves at the same distance to goal at random; a
# label that singles one out teaches the coin flip, and the network, which cannot predict it,
# spreads its probability over the tied moves. Here the expert marks every move as right as its
# own (same distance to goal, into a cell no other agent enters, no swap: PIBT.tied_actions) and
# the loss is -log of the set's probability. Everything else as the priority stage. Warm start: its
# policy at 4922 updates.
#   python -m sigma.train --config sigma/train/recipes/sigma-small-prio-ties.yaml --backend inline --out RUN
# The run behind the shipped checkpoint: benchmarks/training/sigma-small-prio-ties/.
preset: small
variant: sigma
network: {priority_channel: true}
objective: imitation
imitation_ties: true
init_policy: benchmarks/training/sigma-small-prio/policy-4922.pt
seq_len: 8
n_step: 1
batch_size: 32
lr: 0.0005
train_all_agents: true
burn_in_no_grad: true
train_precision: auto  # bfloat16 where the CPU has it natively, else float32
num_actors: 0
demo_actors: 1
dagger_actors: 2
dagger_epsilon: 0.02
learning_starts: 20000
replay_transitions: 1000000
max_episode_steps: 256
demo_settings: [[8, 20], [16, 20], [16, 40], [24, 30], [32, 30], [32, 40], [48, 40], [64, 40]]
start_agents: 16
start_size: 40
max_agents: 64
max_size: 40
total_updates: 20000
checkpoint_every: 250
snapshot_every: 500
eval_every: 500
eval_episodes: 20
eval_setting: [32, 40]
log_every_s: 60
threads_per_process: 2
