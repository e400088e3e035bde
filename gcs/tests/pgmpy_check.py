"""Cross-check of cairn-gcs's variable elimination against pgmpy (the paper's library, Sec. 4.1).

Reads the network JSON (cairn_kb::network::Network::to_json) and a list of queries
{"node": ..., "evidence": {...}}, builds a pgmpy DiscreteBayesianNetwork from TabularCPDs,
answers every query with pgmpy's VariableElimination, and prints the posteriors as JSON.
Usage: python pgmpy_check.py NETWORK.json QUERIES.json
"""
import itertools
import json
import sys
import warnings

warnings.filterwarnings("ignore")

from pgmpy.factors.discrete import TabularCPD  # noqa: E402
from pgmpy.inference import VariableElimination  # noqa: E402
from pgmpy.models import DiscreteBayesianNetwork  # noqa: E402


def build(net):
    nodes = {n["name"]: n for n in net["nodes"]}
    model = DiscreteBayesianNetwork([(p, n["name"]) for n in net["nodes"] for p in n["parents"]])
    for n in net["nodes"]:
        model.add_node(n["name"])
    for n in net["nodes"]:
        parents = n["parents"]
        rows = {tuple(r["given"]): r["p"] for r in n["cpt"]}
        # pgmpy wants one column per parent configuration, first parent slowest.
        configs = list(itertools.product(*[nodes[p]["states"] for p in parents]))
        columns = [rows[tuple(c)] for c in configs]
        values = [[col[s] for col in columns] for s in range(len(n["states"]))]
        names = {n["name"]: n["states"], **{p: nodes[p]["states"] for p in parents}}
        cpd = TabularCPD(
            n["name"],
            len(n["states"]),
            values,
            evidence=parents or None,
            evidence_card=[len(nodes[p]["states"]) for p in parents] or None,
            state_names=names,
        )
        model.add_cpds(cpd)
    if not model.check_model():
        raise SystemExit("pgmpy rejected the model")
    return model


def main():
    net = json.load(open(sys.argv[1]))
    queries = json.load(open(sys.argv[2]))
    ve = VariableElimination(build(net))
    out = []
    for q in queries:
        r = ve.query([q["node"]], evidence=q["evidence"] or None, show_progress=False)
        states = r.state_names[q["node"]]
        by_name = dict(zip(states, [float(v) for v in r.values]))
        order = next(n["states"] for n in net["nodes"] if n["name"] == q["node"])
        out.append([by_name[s] for s in order])
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
