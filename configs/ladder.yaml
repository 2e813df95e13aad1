# The ladder's primary config.  Schema: ladder.config.LadderConfig (ConfigStore: ladder_schema).
# Composition: schema <- this file <- the step file (configs/step/step_XX.yaml, @package _global_)
# <- command-line overrides (they always win).  `python -m ladder step=17` is rewritten to the group
# choice `step=step_17` before Hydra parses it; `python -m ladder` alone is the default run:
# `step=00 scene=cornell_1al` at 64x64 (a quick CPU run).
defaults:
  - ladder_schema
  - _self_
  - step: step_00

res: 64
warmup: 16
seeds: 3
reference:
  spp: 1024        # references are cached under ${results_dir}/references, keyed by scene/res/spp/code
  sampler: power

hydra:
  job:
    name: ladder
    chdir: false
  job_logging:
    loggers:
      jax:
        level: WARNING
      absl:
        level: WARNING
  run:
    dir: ${results_dir}/step_${ladder_tag:${step.id}}/${name}
  sweep:
    dir: ${results_dir}/step_${ladder_tag:${step.id}}/multirun_${name}
    subdir: ${hydra.job.num}
  callbacks:
    aggregate:
      _target_: ladder.callbacks.AggregateCallback
