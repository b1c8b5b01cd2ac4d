"""The shared core: what the bench's runtime and the simulated target both build on.

The plant's parameters (model), reading config files and phrasing their errors (loading), and
numerics. It imports nothing of ours but `drivers` (whose `Strict` is the typed-config base), so
`sim_target` may import it without importing the bench's runtime.
"""
