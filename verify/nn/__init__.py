"""DNN-aware checking: what *this* network outputs on a class of inputs (issue 16).

network.py reads an MLP the way runtime/dnn.py loads it; bounds.py propagates sound interval and
linear (CROWN-style) bounds through it; solve.py decides "is there an input in this class where the
outputs satisfy this condition?" by branch and bound with an exact MILP leaf; cache.py keeps the
answers per (model hash, class, condition).
"""
