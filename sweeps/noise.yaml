# Study 1: observation noise.  Run: lfo sweep sweeps/noise.yaml   (about 12 min here)
study: noise
question: How does the observation noise sigma_z of the expert's positions degrade the inferred labels (the paper's online MAP vs forward-backward smoothing vs Viterbi) and the mission performance of Phi_IMM learned from them?
stages: [evaluate]
base:                          # the studies' common scale: 25 x 20 = 500 demonstration episodes,
  mission.n_missions: 25       # 6 x 20 = 120 evaluation episodes per policy (the paper's count)
  evaluate.n_missions: 6
  evaluate.equivalence_missions: 6     # no equivalence runs beyond them: no sweep reports the test
vary:
  noise.sigma_z: [0.0025, 0.01, 0.02, 0.04]   # m; the default is 0.01
columns:
  - {name: online MAP (paper), metric: "reports/label/metrics.json:online.accuracy"}
  - {name: one-step lag, metric: "reports/label/metrics.json:lagged.accuracy"}
  - {name: smoothed, metric: "reports/label/metrics.json:smoothed.accuracy"}
  - {name: Viterbi, metric: "reports/label/metrics.json:viterbi.accuracy"}
  - {name: Phi_IMM test vs truth, metric: "reports/train/imm.json:test_accuracy_vs_truth"}
  - {name: Phi_IMM imitation, metric: "reports/evaluate/metrics.json:policies.phi_imm.imitation_accuracy"}
  - {name: Phi_IMM mission, metric: "reports/evaluate/metrics.json:policies.phi_imm.mission_performance",
     wilson: ["reports/evaluate/metrics.json:policies.phi_imm.thwarted", "reports/evaluate/metrics.json:policies.phi_imm.breached"]}
  - {name: expert mission, metric: "reports/evaluate/metrics.json:policies.expert.mission_performance",
     wilson: ["reports/evaluate/metrics.json:policies.expert.thwarted", "reports/evaluate/metrics.json:policies.expert.breached"]}
plot:
  x: noise.sigma_z
  x_label: observation noise sigma_z [m]
  log_x: true
  panels:
    "Inference accuracy (labels vs the true controller)": [online MAP (paper), one-step lag, smoothed, Viterbi]
    "Phi_IMM": [Phi_IMM test vs truth, Phi_IMM imitation]
    "Mission performance (95% Wilson)": [Phi_IMM mission, expert mission]
