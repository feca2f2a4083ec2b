# CPU recipe, the blocked stage: the ties stage (sigma-small-prio-ties.yaml) with the cross-entropy
# weighted 4 to 1 at blocked agent-steps, where another agent stands in a cell one step closer to
# the agent's goal (`sigma.grid.blocked`). The yielding decisions live there and they are few:
# greedy rollouts of the ties-stage policy with PIBT labelling beside them
# (benchmarks/label_agreement.py, first 50 instances) put 3.6 % of the agent-steps at 16 agents and
# 8.0 % at 32 where the expert yields, and the policy agreed with it on 69 % and 47 % of those (99 %
# in free states).
# In training, 27 to 33 % of the trained agent-steps are blocked; 4 to 1 gives them about 60 % of
# the loss. Everything else as the ties stage; warm start: the ties run's policy where it
# stopped (4836 updates).
#   python -m sigma.train --config sigma/train/recipes/sigma-small-prio-blocked.yaml --backend inline --out RUN
preset: small
variant: sigma
network: {priority_channel: true}
objective: imitation
imitation_ties: true
imitation_blocked_weight: 4.0
init_policy: benchmarks/training/sigma-small-prio-ties/policy-4836.pt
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
