# Small training run for CPUs: few epochs, a small model (see experiment train_cpu).
epochs: 3
batch_size: 256
lr: 1.0e-3
weight_decay: 1.0e-7
val_fraction: 0.2
seed: 0
rollout_steps: 1       # k > 1: loss over k-step open-loop rollouts
steps_per_call: 200    # minibatches per jitted call
max_val_samples: 100000
eval_rollouts: 20
eval_horizon: 150
