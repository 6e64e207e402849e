# The best settings found (H100, 100 U-shape trials, tracking model: 98 % in 9.25 s
# against 95 % in 9.16 s with paper_sim): the paper preset with the temperature set from
# the cost spread each step instead of the fixed 0.002.
defaults:
  - paper_sim
name: tuned
temperature_mode: adaptive   # lambda = adaptive_scale * (mean - min cost)
adaptive_scale: 0.1
