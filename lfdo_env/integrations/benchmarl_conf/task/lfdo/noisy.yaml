# BenchMARL task lfdo/noisy (python -m benchmarl.run task=lfdo/noisy ...).
# Trains on family noisy; evaluates on the same family with held-out seeds
# (test_seeds: heldout = seed + HELDOUT_SEEDS.start, never a training seed).
# Fields: lfdo_env.integrations.benchmarl.TaskConfig. Written by
# lfdo_env.integrations.benchmarl.write_task_configs(); do not edit by hand.
scenario: paper
family: noisy
control: residual
duration: null
shared_reward: false
seed_offset: 0
test_family: null
test_seeds: heldout
render: false
obs_norm: false
options: {}
