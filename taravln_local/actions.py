"""The vocabulary of A2A: the actions the navigator may answer and a label may hold, and the subtask states.

The strings are the authors' exactly, brackets and upper case included -- the faithful judge compares
them with ``==``, so ``"FORWARD"`` or ``"[Forward]"`` are wrong answers (see ``protocol/judge.py``).
``[WAIT]`` only appears in labels: ambiguous or transition time, where either neighbour's action counts.

    >>> STOP in ACTIONS, WAIT in ACTIONS, WAIT in LABEL_ACTIONS
    (True, False, True)

Besides its action, each navigator answer keeps or changes the state of one subtask: ``STATES`` are the
words the prompt offers and ``CHANGES`` the only transitions it allows. The subtask tracker applies them
(``roles/subtask_state.py``) and the answer grammar constrains answers to them (``answer_grammar.py``).
"""

from __future__ import annotations

FORWARD = "[FORWARD]"
LEFT_ROTATE = "[LEFT ROTATE]"
RIGHT_ROTATE = "[RIGHT ROTATE]"
STOP = "[STOP]"
WAIT = "[WAIT]"

# The quadruped walks [FORWARD] at 1.3 m/s (the authors' hyperparameter.py ``speed``): the evaluator
# turns remaining FORWARD time into metres with it when a path length is unknown, and the demo set
# draws its frames with it.
FORWARD_SPEED = 1.3

ACTIONS = (FORWARD, LEFT_ROTATE, RIGHT_ROTATE, STOP)  # what the navigator chooses from
LABEL_ACTIONS = ACTIONS + (WAIT,)  # what label.json may hold

STATES = ("pending", "doing", "done")  # a subtask's state, as the navigator prompt names them
CHANGES = (("pending", "doing"), ("doing", "done"))  # the only transitions the navigator prompt allows
