# CPU recipe, the crowd-TD stage: TD learning on crowds from the shipped SIGMA, the direction the
# issue puts first, tried now that the imitation stages have converged (agreement with PIBT on the
# policy's own crowd states rose in the crowd-DAgger stage, SR did not: RESULTS.md "Capacity or
# data?"). The policy's own return judges a yield: a standoff costs every pusher -0.075 a step
# (-0.5 where it collides), stepping aside pays later. The paper's double DQN with the DQfD margin
# term on DAgger labels, which keeps the greedy action near PIBT's while TD re-scales the Q-head
# the imitation stages left as cross-entropy logits. One exploring actor (every agent at epsilon
# 0.1) and one DAgger actor, both on 32 to 64 agents at 40 x 40 only; 256-step episodes and
# 12-step sequences (the longest this machine trains at 0.5 updates/s) so the GRU sees a standoff
# last; batches of 16 sequences of up to 64 agents. The priority channel and network are the
# shipped SIGMA's. Warm start: the shipped SIGMA (the outranked stage at 2500 updates).
#   python -m sigma.train --config sigma/train/recipes/sigma-small-prio-crowd-td.yaml --backend inline --out RUN
# Named before any evaluation (2026-12-22): the snapshot at 2000 updates, on the full 16 / 32-agent
# sets, paired against the shipped SIGMA (sigma.eval.compare).
# Result (2026-12-22): worse at 2000 updates, SR 85.5 / 55.5 % at 16 / 32 agents against the
# shipped 93.0 / 69.0 % (p = 0.017 / 0.0016) (benchmarks/training/sigma-small-prio-crowd-td/).
preset: small
variant: sigma
network: {priority_channel: true}
objective: dqn
init_policy: benchmarks/training/sigma-small-prio-outranked/policy-2500.pt
gamma: 0.99
n_step: 2
seq_len: 12
batch_size: 16
lr: 0.0001
target_update_every: 1000
train_all_agents: true
burn_in_no_grad: true
train_precision: auto  # bfloat16 where the CPU has it natively, else float32
num_actors: 1
epsilon_base: 0.1
explore_all_agents: true
demo_actors: 0
dagger_actors: 1
dagger_epsilon: 0.02
demo_margin: 0.8
demo_weight: 1.0
learning_starts: 20000
replay_transitions: 1000000
max_episode_steps: 256
demo_settings: [[32, 40], [48, 40], [64, 40]]
start_agents: 32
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
