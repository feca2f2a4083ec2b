# CPU recipe, the stuck stage: the outranked stage (sigma-small-prio-outranked.yaml) with an eighth
# observation channel, `network.stuck_steps: 8`: which agents in view, this one included, have
# stood still off their goals for 8 steps or more (`sigma.grid.GridEnv(stuck_steps=8)`).
# Why: greedy episodes that fail end frozen, not wandering. Of the 179 agents off their goals at
# the 512-step limit in the 20 of the first 50 32-agent instances that the outranked stage at
# 2000 updates did not solve, 174 had not moved in the last 32 steps, all of them blocked, 94 of
# them beside a free cell. A frozen view gives a deterministic policy the same action forever;
# this channel changes the view once the standoff has lasted, and DAgger labels those states
# with PIBT's way out. Warm start: the outranked stage at 2500 updates, widened with zero
# weights on the new channel (it decides as before until trained).
#   python -m sigma.train --config sigma/train/recipes/sigma-small-prio-stuck.yaml --backend inline --out RUN
# Result (2026-12-22): no gain at 2500 updates, SR 91.0 / 61.5 % at 16 / 32 agents against the
# outranked stage's 93.0 / 69.0 % (benchmarks/training/sigma-small-prio-stuck/README.md).
preset: small
variant: sigma
network: {priority_channel: true, stuck_steps: 8}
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
