# A batch of sweep workers as an Indexed Job: each pod is one worker that pulls jobs from
# the coordinator Service and exits 0 after 120 s without work, which completes its index.
# Scale with `completions`/`parallelism`; cpu requests = slots x threads.
apiVersion: batch/v1
kind: Job
metadata:
  name: sweep-workers
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimit: 16
  template:
    spec:
      restartPolicy: OnFailure
      # Kubernetes sends TERM and waits this long: the worker drains (hands back what cannot
      # finish in --grace-s) well within it.
      terminationGracePeriodSeconds: 90
      containers:
        - name: worker
          image: sweep:latest
          command: ["/usr/local/bin/worker"]
          args:
            - "--server"
            - "http://sweep-coordinator:8080"
            - "--slots"
            - "2"
            - "--threads"
            - "1"
            - "--exit-when-idle"
            - "120"
            - "--grace-s"
            - "60"
            - "--name"
            - "k8s-$(POD_NAME)-$(JOB_COMPLETION_INDEX)"
          env:
            - name: SWEEP_TOKEN
              valueFrom:
                secretKeyRef: {name: sweep-token, key: token}
            - name: POD_NAME
              valueFrom:
                fieldRef: {fieldPath: metadata.name}
            - name: JOB_COMPLETION_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: "metadata.annotations['batch.kubernetes.io/job-completion-index']"
          resources:
            requests: {cpu: "2", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
