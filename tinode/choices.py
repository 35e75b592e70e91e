"""The named choices of the library, one list each: sampler backends, product dtypes, activations.

Kept apart from the modules that implement them (torch, Taichi) so that the
CLI can offer them, and `--help` print them, without importing either. The
integrators are not listed here: their names are the keys of their registry,
tinode.integrators, which imports neither.
"""

# Sampler backends (tinode.sampler): 'auto' picks one per batch.
BACKENDS = ("auto", "torch", "taichi-fused", "taichi-split")
# Dtypes of the split backend's hidden-layer products: 'auto' picks bfloat16 where the CPU has AMX.
MATMULS = ("auto", "float32", "bfloat16")
# Activations of the dynamics network (tinode.network).
ACTIVATIONS = ("tanh", "silu")
# Training: how flow matching draws its times, and the likelihood objective's trace and probes (tinode.flow).
TIME_SAMPLINGS = ("uniform", "logit-normal")
TRACES = ("hutchinson", "exact")
PROBES = ("rademacher", "gaussian")
# What a wrist factor is conditioned on (tinode.factors).
WRIST_CONDITIONS = ("auto", "rotation", "pose")
