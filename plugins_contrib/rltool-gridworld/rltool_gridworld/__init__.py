"""Example third-party rltool plugins: a gridworld env and tabular Q-learning."""
