# Study 2: the IMM's transition matrix Pi.  Run: lfo sweep sweeps/imm_transition.yaml  (about 4 min;
# the demonstrations come from the run-cache when sweeps/noise.yaml ran first)
study: imm_transition
question: How sensitive is inference to the assumed stay-probability Pi[i, i] of the IMM, and does re-estimating Pi by EM (Baum-Welch) from the unlabelled demonstrations recover the best fixed choice?
stages: [label]
base:
  mission.n_missions: 25
  evaluate.n_missions: 6
  evaluate.equivalence_missions: 6     # no equivalence runs beyond them: no sweep reports the test
points:
  - {label: "stay 0.9 (default)", set: {imm.stay_probability: 0.9}}
  - {label: "stay 0.97", set: {imm.stay_probability: 0.97}}
  - {label: "stay 0.99", set: {imm.stay_probability: 0.99}}
  - {label: "stay 0.998", set: {imm.stay_probability: 0.998}}
  - {label: "stay 0.9999", set: {imm.stay_probability: 0.9999}}
  - {label: "EM from 0.9 (5 it.)", set: {imm.stay_probability: 0.9, imm.em_iterations: 5}}
  - {label: "EM from 0.99 (5 it.)", set: {imm.stay_probability: 0.99, imm.em_iterations: 5}}
columns:
  - {name: online MAP (paper), metric: "reports/label/metrics.json:online.accuracy"}
  - {name: one-step lag, metric: "reports/label/metrics.json:lagged.accuracy"}
  - {name: smoothed, metric: "reports/label/metrics.json:smoothed.accuracy"}
  - {name: Viterbi, metric: "reports/label/metrics.json:viterbi.accuracy"}
plot:
  x: label
  panels:
    "Inference accuracy (labels vs the true controller)": [online MAP (paper), one-step lag, smoothed, Viterbi]
