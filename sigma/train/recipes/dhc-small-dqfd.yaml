# CPU recipe: DHC (the ablation: SIGMA without its sheaf parts), small preset.
# DQfD: a pre-training phase on PIBT expert episodes alone (settings up to 16 agents on
# 40 x 40), then a curriculum from 3 agents on 10 x 10 with one exploring actor beside one
# expert actor. Every agent of a replayed step is trained (train_all_agents), burn-in steps
# get no encoder gradient and the learner's encoder runs in bfloat16: together about 12x the
# training targets per second of sigma-small-demo on a CPU with AMX. The expert actor keeps
# playing the pre-training settings (demo_settings), so that large-map demonstrations stay in
# the replay while the curriculum is still on small maps; the single exploring actor uses
# epsilon 0.2 (Ape-X's 0.4 is meant for the most exploratory of many actors).
preset: small
variant: dhc
seq_len: 8
batch_size: 32
lr: 0.0005
target_update_every: 1000
train_all_agents: true
burn_in_no_grad: true
train_precision: auto  # bfloat16 where the CPU has it natively, else float32
num_actors: 1
epsilon_base: 0.2
demo_actors: 1
learning_starts: 2000
replay_transitions: 400000
max_episode_steps: 256
pretrain_updates: 4000
pretrain_episodes: 480
pretrain_settings: [[4, 10], [8, 20], [16, 20], [8, 40], [16, 40], [12, 30]]
demo_settings: [[4, 10], [8, 20], [16, 20], [8, 40], [16, 40], [12, 30]]
start_agents: 3
max_agents: 16
start_size: 10
max_size: 40
total_updates: 9000
checkpoint_every: 500
eval_every: 1000
eval_episodes: 20
eval_setting: [8, 20]
log_every_s: 60
