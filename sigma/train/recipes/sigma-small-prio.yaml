# CPU recipe, the priority stage of the shipped SIGMA checkpoint (after stage 4): imitation of PIBT with the priority
# channel. The network also sees which agents in view outrank it by PIBT's priority rule (steps
# since last on the goal, ties by start distance), the rule the expert's labels follow, so that
# two agents in mirror positions no longer get opposite labels for the same input. Pure
# imitation (cross-entropy on the labels, no TD, no target network): one expert actor plays
# PIBT, two DAgger actors play the policy and label every state with PIBT's action there, on
# crowds of 8 to 64 agents. Warm start from stage 4 (sigma-small-crowd at 22000 updates), its
# first convolution widened with zero weights for the new channel.
#   python -m sigma.train --config sigma/train/recipes/sigma-small-prio.yaml --backend inline --out RUN
# The run behind the shipped checkpoint, in four parts: benchmarks/training/sigma-small-prio/.
preset: small
variant: sigma
network: {priority_channel: true}
objective: imitation
init_policy: benchmarks/training/sigma-small-crowd/policy-22000.pt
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
