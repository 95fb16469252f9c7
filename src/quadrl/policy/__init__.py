"""The learned policy itself, below both its users: the actor network (:mod:`quadrl.policy.actor`)
and the policy-file format (:mod:`quadrl.policy.file`). :mod:`quadrl.rl` trains and writes
them, :mod:`quadrl.controllers.learned` reads and flies them; neither imports the other.

Nothing is imported here, so ``python -m quadrl.policy.file`` runs its module once.
"""
