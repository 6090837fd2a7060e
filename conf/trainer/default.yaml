# Lightning Trainer on this machine: one CPU process.
accelerator: cpu
devices: 1
num_nodes: 1
strategy: auto
precision: 32-true
deterministic: true
num_threads: 2
log_every_n_steps: 10
