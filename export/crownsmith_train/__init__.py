"""crownsmith_train: data, model, losses, training and ONNX export for crownsmith.

Everything here is millimetres in the scanner frame unless a docstring says "model frame"
(see ``models-spec/crown-completion-v1.md``).
"""

__version__ = "0.1.0"
