# CPU recipe, the outranked stage: the blocked stage (sigma-small-prio-blocked.yaml) with a further
# factor 4 on the cross-entropy where every agent blocking this one is ahead of it in PIBT's order
# (`sigma.grid.outranked`, read from the priority channel), so 16 to 1 against free states there.
# Those are the standoffs where the priority rule says "do not push" and all it needs is in view;
# the blocked stage raised the policy's agreement with PIBT's yield in the head-on ones at 32
# agents from 58 to 70 % but moved the full-set SR by noise only
# (benchmarks/training/sigma-small-prio-blocked/README.md). Warm start: the blocked stage's end
# (2189 updates).
#   python -m sigma.train --config sigma/train/recipes/sigma-small-prio-outranked.yaml --backend inline --out RUN
preset: small
variant: sigma
network: {priority_channel: true}
objective: imitation
imitation_ties: true
imitation_blocked_weight: 4.0
imitation_outranked_weight: 4.0
init_policy: benchmarks/training/sigma-small-prio-blocked/policy-2189.pt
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
