"""The learned policy itself, below both its users: the actor network (:mod:`quadrl.policy.actor`),
the policy-file format (:mod:`quadrl.policy.file`), the adaptive controller's window
(:mod:`quadrl.policy.history`), the position integral on what a policy reads
(:mod:`quadrl.policy.integral`) and the two put together step by step (:mod:`quadrl.policy.inputs`). :mod:`quadrl.rl` trains and writes
them, :mod:`quadrl.controllers.learned` reads and flies them; neither imports the other.

Nothing is imported here, so ``python -m quadrl.policy.file`` runs its module once.
"""
