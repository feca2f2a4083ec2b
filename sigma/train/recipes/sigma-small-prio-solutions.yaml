# CPU recipe, issue 43: whole LaCAM solutions followed along (MAPF-GPT's data), offline. The
# shipped SIGMA's network, inputs and loss (the outranked stage: priority channel, imitation with
# blocked and outranked steps weighed 4 x and 16 x, the section loss kept), warm-started from it;
# only the data changes: every agent's observation labelled with its move in ONE joint LaCAM
# solution of the instance, followed from start to end (`sigma.train.solutions`: 40 x 40 and
# 60 x 60 rooms, 20 x 20 and 40 x 40 random maps, 8 to 128 agents), later with DDG's delta
# windows (`sigma.train.delta`) as at most a quarter of each batch. LaCAM's labels are single
# moves (no tie sets). Every agent-step of the data weighs the same.
#   python -m sigma.train.solutions generate DATA
#   python -m sigma.train --config sigma/train/recipes/sigma-small-prio-solutions.yaml --data DATA --out RUN [--resume]
# Pre-registered (RESULTS.md, "Issue 43"), before any evaluation of this run: greedy SIGMA, no
# shield, 512-step limit, the project's 40 x 40 sets room-40-4 .. room-40-128 (200 instances
# each) and POGEMA's 128 validation mazes at 64 agents (pogema-mazes); the snapshots at 4000
# updates (the named test) and at 12000 updates (the second named test, before the issue's
# 40 CPU-hour stop), each against the shipped SIGMA with python -m sigma.eval.compare; every
# 1000 updates on the same sets for the curve (descriptive).
preset: small
variant: sigma
network: {priority_channel: true}
objective: imitation
imitation_blocked_weight: 4.0
imitation_outranked_weight: 4.0
init_policy: benchmarks/training/sigma-small-prio-outranked/policy-2500.pt  # the shipped SIGMA
expert_data: runs/solutions  # a folder of shards; --data DIR says where
expert_delta_share: 0.25
data_reload_every: 50
seq_len: 8
n_step: 1
batch_size: 32
lr: 0.0005
train_all_agents: true
burn_in_no_grad: true
train_precision: auto  # bfloat16 where the CPU has it natively, else float32
num_actors: 0
learning_starts: 500000
replay_transitions: 3000000
max_episode_steps: 256
max_agents: 128
total_updates: 100000
checkpoint_every: 100
snapshot_every: 500
eval_every: 500
eval_episodes: 20
eval_setting: [32, 40]
log_every_s: 60
threads_per_process: 2
