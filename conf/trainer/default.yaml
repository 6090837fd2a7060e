# Lightning Trainer on this machine: one CPU process.
accelerator: cpu          # Lightning's accelerator: cpu | gpu | auto
devices: 1                # devices per node
num_nodes: 1              # nodes
strategy: auto            # Lightning's strategy: auto | ddp
precision: 32-true        # Lightning's: 32-true | bf16-mixed (32-true on a CPU without native bf16: AMX, AVX-512 BF16) | 16-mixed (GPU)
deterministic: true       # deterministic algorithms (the demo's metrics reproduce exactly)
num_threads: 2            # torch intra-op threads per process
log_every_n_steps: 10     # optimiser steps between logged training losses
num_sanity_val_steps: 0   # validation batches before training (Lightning's check); 0: none, the first epoch's validation runs the same code
