"""The operator page: a live view of the running daemon with Stop, Veto, Pause and OK."""
