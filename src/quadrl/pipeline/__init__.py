"""What joins the learner to the controllers and the protocol, above all three: the paper's
selection among training runs (:mod:`quadrl.pipeline.selection`, which flies each run's policy
on the payload course) and shipping a run as a named controller (:mod:`quadrl.pipeline.ship`,
``python -m quadrl.pipeline.ship``).

Nothing is imported here, so ``python -m quadrl.pipeline.ship`` runs its module once.
"""
