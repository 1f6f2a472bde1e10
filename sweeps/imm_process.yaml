# Study 6: the IMM's process noise Q = imm.process_std^2 I (its allowance for the model mismatch of
# the barriers, unicycles and wheel limits).  Run: lfo sweep sweeps/imm_process.yaml  (about 6 min;
# the demonstrations come from the run-cache when sweeps/noise.yaml ran first)
study: imm_process
question: Is the IMM over-confident in its controller models - does a larger process noise than the default 0.004 m per step make the labels more accurate, star and wedge in particular?
stages: [label]
base:
  mission.n_missions: 25
  evaluate.n_missions: 6
  evaluate.equivalence_missions: 6     # no equivalence runs beyond them: no sweep reports the test
vary:
  imm.process_std: [0.001, 0.002, 0.004, 0.008, 0.016, 0.032]   # m per step; the default is 0.004
columns:
  - {name: online MAP (paper), metric: "reports/label/metrics.json:online.accuracy"}
  - {name: online balanced, metric: "reports/label/metrics.json:online.balanced_accuracy"}
  - {name: smoothed, metric: "reports/label/metrics.json:smoothed.accuracy"}
  - {name: smoothed balanced, metric: "reports/label/metrics.json:smoothed.balanced_accuracy"}
  - {name: Viterbi, metric: "reports/label/metrics.json:viterbi.accuracy"}
plot:
  x: imm.process_std
  x_label: IMM process noise [m per step]
  log_x: true
  panels:
    "Inference accuracy (labels vs the true controller)": [online MAP (paper), smoothed, Viterbi]
    "Class-balanced": [online balanced, smoothed balanced]
