"""Self-play actors: expecti-max MCTS (EXPI, EXPIRE) and DQN."""
