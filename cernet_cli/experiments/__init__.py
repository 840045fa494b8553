"""The experiments the tool runs, each a function returning a result dataclass or dict that the
CLI and the demo only print: record, generate, perturb, tables (the paper's Tables II/III), demo.
"""
