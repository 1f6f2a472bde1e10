# Study 3: amount of demonstration data (a learning curve).  Run: lfo sweep sweeps/data.yaml  (about 30 min)
# (1000 episodes was a point at the first scenario, whose episodes were 3.5x shorter: 500 here
# already hold more steps than 1000 did then)
study: data
question: How much demonstration data do Phi_GT and Phi_IMM need (50 to 500 episodes) for their test accuracy, imitation accuracy and mission performance?
stages: [evaluate]
base:
  mission.episodes_per_mission: 10   # 10 episodes per mission, so that n_missions x 10 = 50 ... 500
  evaluate.n_missions: 6             # 120 evaluation episodes per policy
  evaluate.equivalence_missions: 6     # no equivalence runs beyond them: no sweep reports the test
points:
  - {label: "50 episodes", set: {mission.n_missions: 5}}
  - {label: "100 episodes", set: {mission.n_missions: 10}}
  - {label: "250 episodes", set: {mission.n_missions: 25}}
  - {label: "500 episodes", set: {mission.n_missions: 50}}
columns:
  - {name: Phi_GT test, metric: "reports/train/gt.json:test_accuracy"}
  - {name: Phi_IMM test vs truth, metric: "reports/train/imm.json:test_accuracy_vs_truth"}
  - {name: Phi_GT imitation, metric: "reports/evaluate/metrics.json:policies.phi_gt.imitation_accuracy"}
  - {name: Phi_IMM imitation, metric: "reports/evaluate/metrics.json:policies.phi_imm.imitation_accuracy"}
  - {name: Phi_GT mission, metric: "reports/evaluate/metrics.json:policies.phi_gt.mission_performance",
     wilson: ["reports/evaluate/metrics.json:policies.phi_gt.thwarted", "reports/evaluate/metrics.json:policies.phi_gt.breached"]}
  - {name: Phi_IMM mission, metric: "reports/evaluate/metrics.json:policies.phi_imm.mission_performance",
     wilson: ["reports/evaluate/metrics.json:policies.phi_imm.thwarted", "reports/evaluate/metrics.json:policies.phi_imm.breached"]}
  - {name: expert mission, metric: "reports/evaluate/metrics.json:policies.expert.mission_performance"}
plot:
  x: mission.n_missions
  x_label: demonstration missions (10 episodes each)
  log_x: true
  panels:
    "Accuracy vs the expert's choice": [Phi_GT test, Phi_IMM test vs truth, Phi_GT imitation, Phi_IMM imitation]
    "Mission performance (95% Wilson)": [Phi_GT mission, Phi_IMM mission, expert mission]
