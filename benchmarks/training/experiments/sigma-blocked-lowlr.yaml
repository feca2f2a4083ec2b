# Experiment (issue: a SIGMA that yields on its own): the blocked stage at a fifth of its learning
# rate. The ties and blocked stages both gained within their first 500 updates and were flat after
# (full 16 / 32-agent sets: no difference between 2500, 3500 and the blocked stage's 2000); is the
# flat part noise that a step of lr 0.0005 keeps up? Warm start: the blocked run's policy where it
# stopped (2189 updates); everything else as sigma/train/recipes/sigma-small-prio-blocked.yaml.
#   python -m sigma.train --config benchmarks/training/experiments/sigma-blocked-lowlr.yaml --backend inline --out RUN
preset: small
variant: sigma
network: {priority_channel: true}
objective: imitation
imitation_ties: true
imitation_blocked_weight: 4.0
init_policy: benchmarks/training/sigma-small-prio-blocked/policy-2189.pt
seq_len: 8
n_step: 1
batch_size: 32
lr: 0.0001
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
