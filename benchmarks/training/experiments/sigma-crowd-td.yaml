# Experiment (issue: a SIGMA that yields on its own): TD learning on crowded episodes.
# Warm start from the shipped SIGMA (stage 4, 22000 updates); the exploring actor plays 16 to 32
# agents on 40 x 40 (the curriculum starts at 16 agents there) with every agent exploring at
# epsilon 0.1, where a standoff costs -0.5 a step for each pusher and stepping aside pays later;
# the expert and DAgger actors stay as in stage 4 (large maps and crowds kept in the replay);
# 12-step sequences give the GRU a longer memory of being blocked.
#   python -m sigma.train --config benchmarks/training/experiments/sigma-crowd-td.yaml --backend inline --out RUN
preset: small
variant: sigma
init_policy: benchmarks/training/sigma-small-crowd/policy-22000.pt  # stage 4, the SIGMA shipped when it ran
seq_len: 12
batch_size: 32
lr: 0.0005
target_update_every: 1000
train_all_agents: true
burn_in_no_grad: true
train_precision: auto  # bfloat16 where the CPU has it natively, else float32
num_actors: 1
epsilon_base: 0.1
explore_all_agents: true
demo_actors: 1
dagger_actors: 1
learning_starts: 5000
replay_transitions: 400000
max_episode_steps: 256
pretrain_updates: 0
demo_settings: [[4, 10], [8, 20], [16, 20], [8, 40], [16, 40], [12, 30], [24, 40], [32, 40]]
start_agents: 16
start_size: 40
max_agents: 32
max_size: 40
total_updates: 12000
checkpoint_every: 500
snapshot_every: 1000
eval_every: 1000
eval_episodes: 20
eval_setting: [16, 40]
log_every_s: 60
threads_per_process: 2
