"""What a participant sees: the window (``display``), the frame composition and its shader
(``compose``), text screens (``text``), the presenter that runs a person's session on the
display (``presenter``) and the display check and its record (``display_check``)."""
