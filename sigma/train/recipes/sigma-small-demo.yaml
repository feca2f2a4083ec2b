# CPU recipe: SIGMA, small preset, PIBT demonstrations (DQfD margin) from one expert actor
# beside one exploring actor; shorter sequences and batches than the authors' GPU recipe.
preset: small
variant: sigma
seq_len: 8
batch_size: 32
lr: 0.0005
target_update_every: 500
num_actors: 1
demo_actors: 1
learning_starts: 2000
max_episode_steps: 256
start_agents: 3
max_agents: 8
start_size: 10
max_size: 40
total_updates: 200000
checkpoint_every: 500
eval_every: 2000
eval_episodes: 20
eval_setting: [8, 20]
log_every_s: 60
