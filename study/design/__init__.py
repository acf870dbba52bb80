"""What a study is: the protocol file (``protocol``), who sees which scene in which condition
and order (``assignment``), and the stimuli each trial shows with their probe truth
(``stimuli``)."""
