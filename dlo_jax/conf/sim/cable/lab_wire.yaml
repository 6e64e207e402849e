# The paper's pre-bent wire (section 5, scenario 3): 0.5 m long, 1.5 mm diameter, "thinner
# and more flexible", bent to one side. Estimates, see docs/cables.md: a stranded 0.25 mm^2
# wire (14 x 0.15 mm copper, E 120 GPa) gives EI = 4.2e-5 N m^2, here 3.7e-5 (the measured
# 6.0e-5 of Chen, Bretl & Pham's thinnest wire is the nearest published value); GJ / EI = 1.2;
# 4.4 g/m as capsule density 2260 kg/m^3; pre-bend radius 0.2 m (a wire off a spool).
n_capsules: 50
length: 0.5          # [m]
radius: 0.00075      # [m]
youngs_modulus: 1.5e8
shear_modulus: 9.0e7
damping: 1.9e-4      # [Nms/rad]: relaxation time 0.05 s
density: 2260.0      # [kg/m^3]
armature: 1.0e-4
rest_curvature: 5.0  # [1/m]: radius 0.2 m; needs sim.model=planar
