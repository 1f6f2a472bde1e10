# Study 7: the IMM's motion models: the paper's nominal sat(f_j) vs sat(f_j) through the barrier QP's
# pair rows (docs/inference.md).  Run: lfo sweep sweeps/imm_motion_model.yaml
study: imm_motion_model
question: Does modelling the safety filter in every controller's motion model let the IMM recognise star and wedge, and what does it change for Phi_IMM (test accuracy against the truth, imitation, mission)?
stages: [evaluate]
base:
  mission.n_missions: 25
  evaluate.n_missions: 6
  evaluate.equivalence_missions: 6     # no equivalence runs beyond them: no sweep reports the test
points:
  - {label: "nominal (paper)", set: {imm.motion_model: nominal}}
  - {label: "safety-filtered (default)", set: {imm.motion_model: safety_filtered}}
columns:
  - {name: online MAP (paper), metric: "reports/label/metrics.json:online.accuracy"}
  - {name: online balanced, metric: "reports/label/metrics.json:online.balanced_accuracy"}
  - {name: online star, metric: "reports/label/metrics.json:online.per_controller.star"}
  - {name: online wedge, metric: "reports/label/metrics.json:online.per_controller.wedge"}
  - {name: smoothed, metric: "reports/label/metrics.json:smoothed.accuracy"}
  - {name: smoothed balanced, metric: "reports/label/metrics.json:smoothed.balanced_accuracy"}
  - {name: Phi_IMM test vs truth, metric: "reports/train/imm.json:test_accuracy_vs_truth"}
  - {name: Phi_IMM imitation, metric: "reports/evaluate/metrics.json:policies.phi_imm.imitation_accuracy"}
  - {name: Phi_IMM mission, metric: "reports/evaluate/metrics.json:policies.phi_imm.mission_performance",
     wilson: ["reports/evaluate/metrics.json:policies.phi_imm.thwarted", "reports/evaluate/metrics.json:policies.phi_imm.breached"]}
plot:
  x: label
  panels:
    "Inference (labels vs the true controller)": [online MAP (paper), online balanced, online star, online wedge, smoothed, smoothed balanced]
    "Phi_IMM": [Phi_IMM test vs truth, Phi_IMM imitation]
    "Mission performance (95% Wilson)": [Phi_IMM mission]
