"""What can be exported, and to what: plain names, so that the CLI, the package and its
exporters read them without importing each other."""

EXPORTABLE = ("fully-learned", "fixed", "cascade", "adaptive")
"""Controllers that can be exported: the learned ones, a policy file drives them (the adaptive one
with its history window as state, :mod:`quadrl.deploy.policy`)."""
FORMATS = ("onnx", "c", "safetensors")
"""Export formats."""
