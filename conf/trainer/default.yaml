# Lightning Trainer on this machine: one CPU process.
accelerator: cpu
devices: 1
num_nodes: 1
strategy: auto
precision: 32-true        # bf16-mixed: about 2x faster training on a CPU with AMX / AVX-512 BF16 (falls back to 32-true without)
deterministic: true
num_threads: 2
log_every_n_steps: 10
