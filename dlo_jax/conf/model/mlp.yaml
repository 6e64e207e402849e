# The faster model of the paper's future work: an MLP over all nodes at once.
kind: mlp
hidden: 512
layers: 3
# cable parameters the model is told (dataset.randomize keys, docs/model.md "Conditioned on the cable"); [] = none
condition: []
