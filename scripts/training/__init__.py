"""Training-only code (numpy MLP, data set assembly, ONNX export). Never imported by the add-on."""
