# The best settings found (benchmarks/RESULTS.md, Closed-loop control): the paper preset
# with the temperature set from the cost spread each step instead of the fixed 0.002.
defaults:
  - paper_sim
name: tuned
temperature_mode: adaptive   # lambda = adaptive_scale * (mean - min cost)
adaptive_scale: 0.1
