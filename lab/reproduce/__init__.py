"""`cogol reproduce NAME`: the experiments of docs/results.md, each writing NAME.json and NAME.png into
DIR/NAME/<protocol>/ (`results`; the experiments and their protocol classes: `experiments.EXPERIMENTS`).

| name      | what                                                                      | module      |
|-----------|---------------------------------------------------------------------------|-------------|
| tracking  | Figure 4: returns per z, 4 algos x 10 seeds                               | tracking.py |
| belief    | Figure 3: belief mean/variance against t, decoder reconstruction          | belief.py   |
| cheetah   | Figures 5-6: Cheetah-Goal train/test returns, situation patterns          | cheetah.py  |
| inventory | profit and fill rate against the classical rules, one test pattern from a CSV | inventory.py|
| deploy    | a policy through the node stack with a feed replaying test data vs offline | deploy.py   |
| theory    | Theorem 3.1 on a finite CS-MDP: coverage conditions, estimated test model  | theory.py   |
"""
from lab.reproduce.belief import BeliefExperiment, run_belief
from lab.reproduce.cheetah import CheetahExperiment, run_cheetah
from lab.reproduce.deploy import DeployExperiment, run_deploy
from lab.reproduce.experiments import EXPERIMENTS, reproduce
from lab.reproduce.inventory import InventoryExperiment, run_inventory
from lab.reproduce.results import write_result
from lab.reproduce.runs import Protocol
from lab.reproduce.theory import TheoryExperiment, run_theory
from lab.reproduce.tracking import TrackingExperiment, run_tracking

__all__ = ["EXPERIMENTS", "BeliefExperiment", "CheetahExperiment", "DeployExperiment", "InventoryExperiment",
           "Protocol", "TheoryExperiment", "TrackingExperiment", "reproduce", "run_belief", "run_cheetah",
           "run_deploy", "run_inventory", "run_theory", "run_tracking", "write_result"]
