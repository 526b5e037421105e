# @package _global_
# GTN: relative-frame features, logistic branch and edge selectors (the paper's method).
method: gtn
