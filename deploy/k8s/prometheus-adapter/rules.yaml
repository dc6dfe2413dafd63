# prometheus-adapter configuration: per-pod custom metrics from the series the service exports.
rules:
  - seriesQuery: 'fishdreamer_queue_depth{namespace!="",pod!=""}'
    resources:
      overrides:
        namespace: {resource: "namespace"}
        pod: {resource: "pod"}
    name:
      matches: "^fishdreamer_queue_depth$"
      as: "fishdreamer_queue_depth"
    # a gauge sampled every 15 s: average it so one scrape between batches does not decide the scale; one
    # value per pod (max by pod), since a ServiceMonitor and the prometheus.io/scrape annotations can both
    # scrape a pod and give it two series
    metricsQuery: 'max by (<<.GroupBy>>) (avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m]))'
