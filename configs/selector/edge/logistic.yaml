# Edge selectors of the network's nodes: one-vs-rest L2 logistic regression over a node's successors.
selector_type: LogisticSelector
params:
  l2: 0.1
  novelty_per_class: true
