"""`make bench`: the benchmarks that write docs/benchmarks.md (`main`), the distributed loop's
rates (`loop`) and the process-tree watcher they share (`watch`)."""
