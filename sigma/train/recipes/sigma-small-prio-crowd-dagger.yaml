# CPU recipe, the crowd-DAgger stage: the outranked stage (sigma-small-prio-outranked.yaml) with its
# data set to what moved agreement in the offline capacity test (benchmarks/training/capacity.py,
# RESULTS.md "Capacity or data?"): only the policy's own states in crowds (DAgger actors on 32 / 48
# / 64 agents at 40 x 40, episodes cut at 128 steps), no expert episodes, and uniform replay
# (priority_alpha 0) instead of priorities that follow the cross-entropy. There, fitting the
# shipped SIGMA to 600 such episodes raised its agreement with PIBT on held-out episodes' outranked
# steps from 0.665 to 0.700 in 2000 updates and on their yields from 0.470 to 0.558, where 120
# episodes gave nothing and the outranked run's own snapshots stayed at 0.62 to 0.67. Inputs,
# network and loss are the outranked stage's. Warm start: the shipped SIGMA (the outranked stage
# at 2500 updates).
#   python -m sigma.train --config sigma/train/recipes/sigma-small-prio-crowd-dagger.yaml --backend inline --out RUN
# Result (2026-12-22): no gain at 1500 updates, SR 92.0 / 61.5 % at 16 / 32 agents against the
# shipped 93.0 / 69.0 %, though the held-out agreement rose as in the offline fit (yields 0.542)
# (benchmarks/training/sigma-small-prio-crowd-dagger/).
preset: small
variant: sigma
network: {priority_channel: true}
objective: imitation
imitation_ties: true
imitation_blocked_weight: 4.0
imitation_outranked_weight: 4.0
init_policy: benchmarks/training/sigma-small-prio-outranked/policy-2500.pt
seq_len: 8
n_step: 1
batch_size: 32
lr: 0.0005
train_all_agents: true
burn_in_no_grad: true
train_precision: auto  # bfloat16 where the CPU has it natively, else float32
priority_alpha: 0.0
num_actors: 0
demo_actors: 0
dagger_actors: 2
dagger_epsilon: 0.02
learning_starts: 20000
replay_transitions: 1000000
max_episode_steps: 128
demo_settings: [[32, 40], [48, 40], [64, 40]]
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
