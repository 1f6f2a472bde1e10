# Study 5: the imitator's own view of the intruders.  Run: lfo sweep sweeps/imitator_view.yaml
study: imitator_view
question: Does it matter that the imitator observes the intruders with its own noise draw (independent, the default) rather than the very draw the expert acted on (shared, the first version's measurement)?
stages: [evaluate]
base:
  mission.n_missions: 25
  evaluate.n_missions: 6
  evaluate.equivalence_missions: 6     # no equivalence runs beyond them: no sweep reports the test
points:
  - {label: "independent (default)", set: {noise.imitator_view: independent}}
  - {label: "shared", set: {noise.imitator_view: shared}}
columns:
  - {name: online MAP (paper), metric: "reports/label/metrics.json:online.accuracy"}
  - {name: smoothed, metric: "reports/label/metrics.json:smoothed.accuracy"}
  - {name: Phi_IMM test vs truth, metric: "reports/train/imm.json:test_accuracy_vs_truth"}
  - {name: Phi_IMM imitation, metric: "reports/evaluate/metrics.json:policies.phi_imm.imitation_accuracy"}
  - {name: Phi_IMM mission, metric: "reports/evaluate/metrics.json:policies.phi_imm.mission_performance",
     wilson: ["reports/evaluate/metrics.json:policies.phi_imm.thwarted", "reports/evaluate/metrics.json:policies.phi_imm.breached"]}
plot:
  x: label
  panels:
    "Inference accuracy": [online MAP (paper), smoothed]
    "Phi_IMM": [Phi_IMM test vs truth, Phi_IMM imitation]
    "Mission performance (95% Wilson)": [Phi_IMM mission]
