# controller=hold with its plan library offered to the approach within 5 cm of the target
# (hold_ramps_within): the model then also judges walking straight to the equilibrium pose
# over 1 .. 20 control steps on the way in. +experiment=lab_2d_cable's preset: the lab
# cable (lighter, less damped than the paper's) swings through the U at speed under
# hold's approach, and such a crossing is not an arrival. On this 2-core CPU (shipped
# mlp_lab_cable, 9 markers through the Kalman estimator, 32 trials of 90 s):
# 32/32 held in 1.86 s against hold's 18/32 in 3.47 s (benchmarks/RESULTS.md, "The lab
# scenarios on the GPU, and the lab cables' models"). Not hold's default: with the paper
# cable on the GPU it held fewer random goals (940/1000 against 972), and not lab_wire's
# (the wire overshoots on the faster ramps: 7/16 against 12/16).
defaults:
  - hold
name: hold_lab
hold_ramps_within: 0.05
