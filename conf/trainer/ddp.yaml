# Lightning DDP: `trainer=ddp trainer.devices=4 trainer.num_nodes=2` (SLURM is detected).
accelerator: gpu
devices: 2
num_nodes: 1
strategy: ddp
precision: 16-mixed
deterministic: false
num_threads: 4
log_every_n_steps: 50
num_sanity_val_steps: 2
