# The paper's lab cable (section 5, scenarios 1 and 2): 0.5 m long, 6 mm diameter. The
# paper gives no moduli; the values below are estimates, see docs/cables.md for each source:
# EI = E pi r^4 / 4 = 1.27e-3 N m^2, within the measured range of insulated cables
# (1.0e-3 and 6.4e-4 N m^2, Chen, Bretl & Pham, arXiv 2310.00911) and close to the paper's
# simulated cable (1.96e-3); GJ / EI = 2G/E = 1.1 as measured there; 50 g/m (3 x 0.75 mm^2
# copper cores in PVC), as capsule density 1260 kg/m^3 (capsules overlap by their caps).
n_capsules: 50
length: 0.5          # [m]
radius: 0.003        # [m]
youngs_modulus: 2.0e7
shear_modulus: 1.1e7
damping: 6.4e-3      # [Nms/rad]: relaxation time d / (EI/L) = 0.05 s
density: 1260.0      # [kg/m^3]
armature: 1.0e-4
rest_curvature: 0.0  # [1/m]
