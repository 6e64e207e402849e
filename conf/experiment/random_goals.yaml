# @package _global_
# Closed-loop control to 1000 random reachable goals (paper: 20.5 %, 13.3 s).
stage: control
defaults:
  - override /eval: random_goals
