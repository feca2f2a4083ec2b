# CPU recipe, the crowd-LaCAM stage: the crowd-DAgger stage (sigma-small-prio-crowd-dagger.yaml)
# with LaCAM as the DAgger expert instead of PIBT (`dagger_expert: lacam`): every state the policy
# visits is labelled with the first move of LaCAM's conflict-free plan from there to the goals.
# Every stage before imitated PIBT's one-step priority rule, and agreement with it stopped
# predicting SR (RESULTS.md "Capacity or data?"); LaCAM's first move is one of PIBT's at only 76
# / 53 / 51 % of PIBT's yields at 32 / 64 / 128 agents on the shipped SIGMA's own states
# (`benchmarks/training/lacam_labels.py`, RESULTS.md "Where it flattened"), so these labels
# decide the standoffs differently. LaCAM's labels are single moves (where it finds no plan in
# 1 s the step keeps PIBT's label and tied set). Inputs, network, loss and data settings are the
# crowd-DAgger stage's. Warm start: the shipped SIGMA (the outranked stage at 2500 updates).
#   python -m sigma.train --config sigma/train/recipes/sigma-small-prio-crowd-lacam.yaml --backend inline --out RUN
# Named before any evaluation (2026-12-22): the snapshot at 1500 updates, on the full 16 / 32-agent
# sets, paired against the shipped SIGMA (sigma.eval.compare).
# Result (2026-12-22): worse, SR 75.0 / 44.5 % at 16 / 32 agents against the shipped 93.0 / 69.0 %
# (p = 4e-07 / 4.8e-09); benchmarks/training/sigma-small-prio-crowd-lacam/README.md.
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
dagger_expert: lacam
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
