# CPU recipe, the claim stage: the outranked stage (sigma-small-prio-outranked.yaml) with an eighth
# observation channel, `network.claim_channel: true`: the cells that agents ahead of this one in
# PIBT's order would step into to get one step closer to their goals
# (`sigma.grid.GridEnv(claim_channel=True)`). Why: where PIBT makes an agent yield, whether its
# blocker is coming through (head-on: the blocker has this agent's cell one step closer to its own
# goal) or going elsewhere decides it, and the paper's view does not show it: each agent sees its
# own heuristic channels only, its neighbours' positions but not where they are heading
# (benchmarks/label_agreement.py splits the yields that way; the outranked stage at 1000 / 2000
# updates followed PIBT in 69 / 64 % of the head-on ones with every blocker ahead, at 32 agents,
# where all the priority rule needs but the blocker's heading is in view). The stuck stage
# (sigma-small-prio-stuck.yaml), one more bit about time, gained nothing. Warm start: the
# outranked stage at 2500 updates (the shipped SIGMA), widened with zero weights on the new
# channel, as the stuck stage was.
#   python -m sigma.train --config sigma/train/recipes/sigma-small-prio-claim.yaml --backend inline --out RUN
# Result (2026-12-22): no gain at 2000 updates, SR 94.0 / 70.0 / 14.0 % at 16 / 32 / 64 agents
# against the outranked stage's 93.0 / 69.0 / 13.0 % (benchmarks/training/sigma-small-prio-claim/).
preset: small
variant: sigma
network: {priority_channel: true, claim_channel: true}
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
