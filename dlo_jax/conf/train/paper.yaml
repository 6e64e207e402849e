# The paper's best training setup (AdamW, MSE on next-step velocities, 80/20 by trajectory).
epochs: 50
batch_size: 128
lr: 1.0e-4
weight_decay: 1.0e-7
val_fraction: 0.2
seed: 0
rollout_steps: 1       # k > 1: loss over k-step open-loop rollouts
steps_per_call: 200    # minibatches per jitted call
max_val_samples: 100000
eval_rollouts: 100     # open-loop evaluation: 100 rollouts of 150 steps (3 s)
eval_horizon: 150
init_from: null        # fine-tune: "pretrained" (the shipped model) or a checkpoint directory
compute_dtype: float32 # bfloat16: the training step's arithmetic (weights stay float32)
