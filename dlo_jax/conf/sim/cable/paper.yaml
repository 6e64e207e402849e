# The paper's simulated cable (section 3.1): 0.5 m, 50 capsules of 1 cm diameter,
# E = 4e6 Pa, G = 1e6 Pa, damping 1 Nms/rad. Density is not given: water's.
n_capsules: 50
length: 0.5          # [m]
radius: 0.005        # [m]
youngs_modulus: 4.0e6
shear_modulus: 1.0e6
damping: 1.0         # [Nms/rad] per joint
density: 1000.0      # [kg/m^3]
armature: 1.0e-4     # [kg m^2] per dof: makes the grip weld hold (docs: "The grip")
rest_curvature: 0.0  # [1/m]
