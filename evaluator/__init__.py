"""`tat eval`: the thesis's metric (§8.3), greedy network-only episodes per weights version
(`service`), their results and report (`results`, `curve`), the kept weights (`kept`) and
`tat export` (`export`)."""
