"""Tools for tuning the ray caster against this machine's GL, not answers to the paper or the users.

``throughput`` (the GL's cost of a trilinear sample: the limit a ray caster runs against),
``control_flow`` (what a branch and an idle lane cost on the GL), ``samples`` (where the
caster's time goes), ``efficiency`` (the samples that matter at the measured throughput, over
our time) and ``revisions`` (our caster at two or more git revisions, side by side) are what a
change to the shader is measured with: ``python -m benchmarks.dev.<name> [--quick]``, one at a
time, by hand. ``benchmarks.all`` (``make bench``) does not run them; their method and current
numbers are in ``docs/benchmarks-dev.md``.
"""
