"""TAT simulator side: protocol, client, observation encoding, Gymnasium env, terminal play."""
