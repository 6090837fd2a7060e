"""Figures in the paper's colours. Every figure shows the vehicle frame with x (forward) up
and y (left) to the left, so what is ahead of the ego vehicle is at the top."""
