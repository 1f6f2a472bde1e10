# Study 4: the policy's input features.  Run: lfo sweep sweeps/features.yaml  (about 6 min; the
# demonstrations and labels come from the run-cache when sweeps/noise.yaml ran first)
study: features
question: Which inputs does the imitator need - does adding the intruders' distances to B, or the previous controller (a memory of the switching), change how well Phi_GT and Phi_IMM imitate the expert?
stages: [evaluate]
base:
  mission.n_missions: 25
  evaluate.n_missions: 6
  evaluate.equivalence_missions: 6     # no equivalence runs beyond them: no sweep reports the test
points:
  - {label: "team + intruders", set: {train.features: [team, intruders]}}
  - {label: "+ distances (default)", set: {train.features: [team, intruders, intruder_distances]}}
  - {label: "+ previous", set: {train.features: [team, intruders, previous_controller]}}
  - {label: "+ distances + previous", set: {train.features: [team, intruders, intruder_distances, previous_controller]}}
columns:
  - {name: Phi_GT test, metric: "reports/train/gt.json:test_accuracy"}
  - {name: Phi_IMM test vs truth, metric: "reports/train/imm.json:test_accuracy_vs_truth"}
  - {name: Phi_GT imitation, metric: "reports/evaluate/metrics.json:policies.phi_gt.imitation_accuracy"}
  - {name: Phi_IMM imitation, metric: "reports/evaluate/metrics.json:policies.phi_imm.imitation_accuracy"}
  - {name: Phi_IMM mission, metric: "reports/evaluate/metrics.json:policies.phi_imm.mission_performance",
     wilson: ["reports/evaluate/metrics.json:policies.phi_imm.thwarted", "reports/evaluate/metrics.json:policies.phi_imm.breached"]}
plot:
  x: label
  panels:
    "Accuracy vs the expert's choice": [Phi_GT test, Phi_IMM test vs truth, Phi_GT imitation, Phi_IMM imitation]
    "Mission performance (95% Wilson)": [Phi_IMM mission]
