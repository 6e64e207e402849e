# The paper's best model: 3 biLSTM layers, 256 units per direction (512 per layer).
kind: bilstm
hidden: 256
layers: 3
# cable parameters the model is told (dataset.randomize keys, docs/model.md "Conditioned on the cable"); [] = none
condition: []
