# Prometheus alerting rules for a phased-amp run (loaded by deploy/prometheus.yml).
#   promtool check rules deploy/alerts.yml;  promtool test rules tests/promtool/alerts-test.yml
groups:
  - name: phased-amp
    rules:
      # The shipped walk/jog/run runs hold agent accuracy 0.98-0.999 from their first minutes on and still
      # learn: the style reward keeps a slope while few style rewards are zero and the logits stay near
      # the LSGAN targets. Collapse is that accuracy with the style reward gone flat: most rewards zero
      # (LSGAN) or agent logits far past the target (either form).
      - alert: PhasedAmpDiscriminatorCollapse
        expr: |
          phased_amp_learner_disc_agent_accuracy > 0.98
          and (phased_amp_learner_style_reward_zero_ratio > 0.5 or phased_amp_learner_disc_agent_logit < -5)
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "discriminator collapse on {{ $labels.instance }}"
          description: >-
            Agent accuracy {{ printf "%.3f" $value }} > 0.98 for 10 minutes with the style reward flat
            (more than half of it zero, or agent logits below -5): the policy gets no style gradient.

      # A counter, so a learner that stopped stepping drops to 0 as well (the per-step gauge would
      # keep its last value).
      - alert: PhasedAmpThroughputDrop
        expr: |
          rate(phased_amp_learner_env_steps_total[5m]) < 0.5 * rate(phased_amp_learner_env_steps_total[30m])
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "training throughput halved on {{ $labels.instance }}"
          description: >-
            Env steps/s over the last 5 minutes ({{ printf "%.0f" $value }}/s) are below half of the
            30-minute rate.

      - alert: PhasedAmpMetricsDown
        expr: up{job=~"phased-amp-(learner|balancer)"} == 0
        for: 2m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.job }} metrics unreachable at {{ $labels.instance }}"
          description: "The learner or the balancer has not answered a scrape for 2 minutes."

      - alert: PhasedAmpActorRestarted
        expr: increase(phased_amp_actor_restarts_total[15m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "rollout actor {{ $labels.actor }} restarted"
          description: "{{ $labels.actor }} was recreated {{ printf \"%.0f\" $value }} time(s) in 15 minutes."

      - alert: PhasedAmpBalancerRestarted
        expr: increase(phased_amp_learner_balancer_restarts_total[15m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "balancer service restarted"
          description: "The learner restarted the balancer service from its last checkpointed state."

      # Stuck: the balancer kept publishing new weight versions in the adaptive phase, yet the
      # task weight the learner trains with never moved.
      - alert: PhasedAmpBalancerWeightsStuck
        expr: |
          phased_amp_learner_phase{phase="adaptive"} == 1
          and on(instance) changes(phased_amp_learner_weights_version[30m]) >= 2
          and on(instance) changes(phased_amp_learner_w_task[30m]) == 0
        labels:
          severity: warning
        annotations:
          summary: "balancer weights stuck in the adaptive phase"
          description: >-
            The learner used 3 or more weight versions in 30 minutes of the adaptive phase and w_task
            did not change once: the moving averages or the bounds hold the weights fixed.
