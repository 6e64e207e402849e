# The faster model of the paper's future work: an MLP over all nodes at once.
kind: mlp
hidden: 512
layers: 3
