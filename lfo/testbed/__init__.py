"""The real Robotarium: experiment export, the runtime an exported ``main.py`` runs,
its cvxopt QP, the import of recordings and rps-vs-lfo comparison (docs/robotarium.md)."""
