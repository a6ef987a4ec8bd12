# The example spec of issue 13, as written: 72 runs (3 scenario cases x (AFL + AFLNN at two
# learning rates) x 2 seeds x 4 plant draws). scripts/sweep.sh studies/example.yaml --dry-run
# lists them; docs/sweeps.md explains every key.
name: example
scenarios:
  - {name: circle, radius: [0.04, 0.06], omega: 6.0}
  - {name: stabilize}
controllers: [afl, aflnn]
profiles: [ideal]
seeds: [0, 1]
set: {nn.eta: [0.1, 0.3]}      # applies to the controllers that have the key
plant: {draws: 4, seed: 7, factors: {m_b: {normal: [1.0, 0.1]}, I_px: {uniform: [0.8, 1.2]}}}
