# @package _global_
# `e2e-scale fit-laws`: scaling laws M1-M4 and the paper's analyses (§5.2, §6.2, appendices C-E).
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
fit_laws:
  metric: fde                  # primary metric of selection, Table 1, 2, 4 and the extrapolation [fde|ade|mr]
  objective: log               # log: squared log residuals of the metric; reference: Alabdulmohsin et al.'s log residual of each law's left-hand side [log|reference]
  ladder_hours: null           # rungs the protocol counts, smallest first; null: the composed ladder's sizes (study) or every hours value of input= [h]
  estimators: [M1, M2, M3, M4]  # estimators compared in the selection and the comparison figure [names]
  selection: select            # select: one estimator by the paper's rule; average: M1-M4 averaged, weighted by validation error (docs/laws-averaging.md) [select|average]
  selection_fit_rungs: 6       # first rungs of ladder_hours the selection fits on (paper: 16-512 h) [rungs]
  selection_val_rungs: 2       # rungs of ladder_hours after those that score the selection (paper: 1024, 2048 h) [rungs]
  short_ladder: fallback       # a ladder shorter than fit + score rungs: fallback uses fallback_estimator; shrink fits all its rungs but the scored ones (>= 3) [fallback|shrink]
  tie_tolerance: 0.01          # lowest validation MSE wins; estimators within this relative margin of it tie, and of those the fewest parameters win (the paper's M2 over M4) [fraction]
  fallback_estimator: M2       # estimator used where the selection cannot run (too few rungs, every fit failed) [name]
  holdout_fit_rungs: 8         # Table 1: rungs the chosen law is refitted on before predicting the rest [rungs]
  improvements_pct: [1.0, 3.0, 5.0]  # FDE improvements over the largest rung to price in hours [%]
  extrapolation_base: fitted   # improvement relative to the law's FDE at the largest rung (fitted) or the observed one [fitted|observed]
  points_rungs: [5, 6, 7, 8]   # appendix Table 4: numbers of first rungs M2 is fitted on [rungs]
  points_estimator: M2         # estimator of the number-of-points study [name]
  metrics: [fde, ade, mr]      # Table 3: metrics compared, each divided by its maximum [names]
  metrics_scenario: all        # Table 3: action type whose metrics are compared [scenario]
  metrics_estimator: M2        # Table 3: estimator fitted to every metric [name]
  baseline_backbone: rn18      # model size: the smaller backbone whose largest-rung FDE is the target [name]
  larger_backbone: rn50        # model size: the larger backbone whose law is inverted [name]
  cameras_compare: [1, 3]      # camera counts compared at one rung [cameras]
  cameras_rung_hours: 512.0    # rung of the camera comparison (the paper's 512 h split) [h]
  bootstrap:
    replicates: 1000           # bootstrap replicates per fit; 0 switches intervals off [count]
    method: pairs              # pairs: resample fitting points; residual: resample log residuals [pairs|residual]
    level: 0.95                # confidence level of the percentile intervals [fraction]
    seed: 0                    # random seed of the resampling [int]
  input: null                  # CSV of metrics (hours,value[,metric,scenario,backbone,cameras,seed]); null: evaluate artifacts
  backbones: null              # evaluate runs to fit without input: backbones; null: this config's [names]
  camera_sets: null            # ... camera sets; null: this config's [names, e.g. front, three]
  seeds: ${oc.select:seeds,null}  # ... training seeds; the top-level seeds= by default; null: this config's train.seed [ints]
  max_hours_by_cameras: {}     # largest rung per camera set, e.g. {three: 1024} (the paper stops 3 cameras there); absent: the ladder's [h]
  backbones_by_cameras: {}     # backbones trained with a camera set, e.g. {three: [rn18]} (the paper's 3 cameras: RN18 only); absent: every backbone [names]
  split: test                  # evaluation split whose metrics are fitted (the geographically disjoint one) [val|test]
  figures: true                # write the PNG figures (false: tables and report only)
