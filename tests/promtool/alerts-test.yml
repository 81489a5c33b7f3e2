# Unit tests of deploy/alerts.yml:  promtool test rules tests/promtool/alerts-test.yml
# Each alert fires on the situation it names and stays quiet on a healthy run (the healthy figures are
# those of the shipped budget runs: agent accuracy 0.999, 10-25 % zero style rewards, logits near -0.8).
rule_files:
  - ../../deploy/alerts.yml
evaluation_interval: 1m

tests:
  - name: discriminator collapse
    interval: 1m
    input_series:
      # LSGAN collapse: accuracy saturated and most style rewards zero.
      - series: 'phased_amp_learner_disc_agent_accuracy{instance="collapsed",job="phased-amp-learner"}'
        values: '0.999x20'
      - series: 'phased_amp_learner_style_reward_zero_ratio{instance="collapsed",job="phased-amp-learner"}'
        values: '0.9x20'
      - series: 'phased_amp_learner_disc_agent_logit{instance="collapsed",job="phased-amp-learner"}'
        values: '-1.4x20'
      # A healthy run: the same accuracy, the style reward still graded.
      - series: 'phased_amp_learner_disc_agent_accuracy{instance="healthy",job="phased-amp-learner"}'
        values: '0.999x20'
      - series: 'phased_amp_learner_style_reward_zero_ratio{instance="healthy",job="phased-amp-learner"}'
        values: '0.1x20'
      - series: 'phased_amp_learner_disc_agent_logit{instance="healthy",job="phased-amp-learner"}'
        values: '-0.8x20'
      # BCE form (never a zero reward): collapse shows in the logits.
      - series: 'phased_amp_learner_disc_agent_accuracy{instance="bce",job="phased-amp-learner"}'
        values: '0.999x20'
      - series: 'phased_amp_learner_style_reward_zero_ratio{instance="bce",job="phased-amp-learner"}'
        values: '0x20'
      - series: 'phased_amp_learner_disc_agent_logit{instance="bce",job="phased-amp-learner"}'
        values: '-7x20'
    alert_rule_test:
      - eval_time: 5m  # pending, not yet 10 minutes
        alertname: PhasedAmpDiscriminatorCollapse
        exp_alerts: []
      - eval_time: 15m
        alertname: PhasedAmpDiscriminatorCollapse
        exp_alerts:
          - exp_labels: {severity: warning, instance: bce, job: phased-amp-learner}
            exp_annotations:
              summary: "discriminator collapse on bce"
              description: >-
                Agent accuracy 0.999 > 0.98 for 10 minutes with the style reward flat (more than half of it
                zero, or agent logits below -5): the policy gets no style gradient.
          - exp_labels: {severity: warning, instance: collapsed, job: phased-amp-learner}
            exp_annotations:
              summary: "discriminator collapse on collapsed"
              description: >-
                Agent accuracy 0.999 > 0.98 for 10 minutes with the style reward flat (more than half of it
                zero, or agent logits below -5): the policy gets no style gradient.

  - name: throughput drop and stall
    interval: 1m
    input_series:
      # 5,000 env steps/s for 40 minutes, then 500/s.
      - series: 'phased_amp_learner_env_steps_total{instance="slow",job="phased-amp-learner"}'
        values: '0+300000x40 12030000+30000x20'
      # 5,000/s for 40 minutes, then no step at all.
      - series: 'phased_amp_learner_env_steps_total{instance="stalled",job="phased-amp-learner"}'
        values: '0+300000x40 12000000x20'
      - series: 'phased_amp_learner_env_steps_total{instance="steady",job="phased-amp-learner"}'
        values: '0+300000x60'
    alert_rule_test:
      - eval_time: 46m  # condition true from about 44m, pending for 5m
        alertname: PhasedAmpThroughputDrop
        exp_alerts: []
      - eval_time: 55m
        alertname: PhasedAmpThroughputDrop
        exp_alerts:
          - exp_labels: {severity: warning, instance: slow, job: phased-amp-learner}
            exp_annotations:
              summary: "training throughput halved on slow"
              description: >-
                Env steps/s over the last 5 minutes (500/s) are below half of the 30-minute rate.
          - exp_labels: {severity: warning, instance: stalled, job: phased-amp-learner}
            exp_annotations:
              summary: "training throughput halved on stalled"
              description: >-
                Env steps/s over the last 5 minutes (0/s) are below half of the 30-minute rate.

  - name: metrics endpoint down
    interval: 1m
    input_series:
      - series: 'up{instance="127.0.0.1:9401",job="phased-amp-balancer"}'
        values: '1 1 0x6'
      - series: 'up{instance="127.0.0.1:9400",job="phased-amp-learner"}'
        values: '1x8'
    alert_rule_test:
      - eval_time: 6m
        alertname: PhasedAmpMetricsDown
        exp_alerts:
          - exp_labels: {severity: warning, instance: "127.0.0.1:9401", job: phased-amp-balancer}
            exp_annotations:
              summary: "phased-amp-balancer metrics unreachable at 127.0.0.1:9401"
              description: "The learner or the balancer has not answered a scrape for 2 minutes."

  - name: restarts
    interval: 1m
    input_series:
      - series: 'phased_amp_actor_restarts_total{actor="actor-0",instance="l",job="phased-amp-learner"}'
        values: '0x30'
      - series: 'phased_amp_actor_restarts_total{actor="actor-1",instance="l",job="phased-amp-learner"}'
        values: '0x5 1x25'
      - series: 'phased_amp_learner_balancer_restarts_total{instance="l",job="phased-amp-learner"}'
        values: '0x5 1x25'
    alert_rule_test:
      - eval_time: 10m
        alertname: PhasedAmpActorRestarted
        exp_alerts:
          - exp_labels: {severity: warning, actor: actor-1, instance: l, job: phased-amp-learner}
            exp_annotations:
              summary: "rollout actor actor-1 restarted"
              description: "actor-1 was recreated 1 time(s) in 15 minutes."
      - eval_time: 25m  # the restart is older than 15 minutes
        alertname: PhasedAmpActorRestarted
        exp_alerts: []
      - eval_time: 10m
        alertname: PhasedAmpBalancerRestarted
        exp_alerts:
          - exp_labels: {severity: warning, instance: l, job: phased-amp-learner}
            exp_annotations:
              summary: "balancer service restarted"
              description: "The learner restarted the balancer service from its last checkpointed state."

  - name: balancer weights stuck in the adaptive phase
    interval: 1m
    input_series:
      # New weights every minute, w_task never moves: stuck.
      - series: 'phased_amp_learner_phase{phase="adaptive",instance="stuck",job="phased-amp-learner"}'
        values: '1x40'
      - series: 'phased_amp_learner_weights_version{instance="stuck",job="phased-amp-learner"}'
        values: '1+1x40'
      - series: 'phased_amp_learner_w_task{instance="stuck",job="phased-amp-learner"}'
        values: '0.5x40'
      # New weights every minute, w_task follows the moving averages: healthy.
      - series: 'phased_amp_learner_phase{phase="adaptive",instance="moving",job="phased-amp-learner"}'
        values: '1x40'
      - series: 'phased_amp_learner_weights_version{instance="moving",job="phased-amp-learner"}'
        values: '1+1x40'
      - series: 'phased_amp_learner_w_task{instance="moving",job="phased-amp-learner"}'
        values: '0.45+0.001x40'
      # No new version in the window (a long refresh interval): not evidence of stuck weights.
      - series: 'phased_amp_learner_phase{phase="adaptive",instance="rare",job="phased-amp-learner"}'
        values: '1x40'
      - series: 'phased_amp_learner_weights_version{instance="rare",job="phased-amp-learner"}'
        values: '4x40'
      - series: 'phased_amp_learner_w_task{instance="rare",job="phased-amp-learner"}'
        values: '0.5x40'
      # The fixed schedule keeps 0.5 / 0.5 by design.
      - series: 'phased_amp_learner_phase{phase="fixed",instance="fixed",job="phased-amp-learner"}'
        values: '1x40'
      - series: 'phased_amp_learner_weights_version{instance="fixed",job="phased-amp-learner"}'
        values: '1+1x40'
      - series: 'phased_amp_learner_w_task{instance="fixed",job="phased-amp-learner"}'
        values: '0.5x40'
    alert_rule_test:
      - eval_time: 35m
        alertname: PhasedAmpBalancerWeightsStuck
        exp_alerts:
          - exp_labels: {severity: warning, phase: adaptive, instance: stuck, job: phased-amp-learner}
            exp_annotations:
              summary: "balancer weights stuck in the adaptive phase"
              description: >-
                The learner used 3 or more weight versions in 30 minutes of the adaptive phase and w_task
                did not change once: the moving averages or the bounds hold the weights fixed.
