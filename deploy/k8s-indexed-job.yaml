# A sweep's shards as a Kubernetes Indexed Job: pod K runs `rig sweep FILE --shard K/N`, K from
# JOB_COMPLETION_INDEX, into a shared volume; merge when the Job completes (docs/slurm.md):
#   kubectl apply -f deploy/k8s-indexed-job.yaml
#   kubectl wait --for=condition=complete --timeout=2h job/rig-sweep
# then run `rig sweep-merge /sweeps/out` in a pod that mounts the same volume.
# Fill in: the image (one build for every pod: the merge checks it), the claim, N and M.
apiVersion: batch/v1
kind: Job
metadata:
  name: rig-sweep
spec:
  completionMode: Indexed
  completions: 12          # N: shards
  parallelism: 6           # M: shards running at once
  backoffLimitPerIndex: 1  # a failed shard runs again once (a new attempt folder), the others go on
  maxFailedIndexes: 12
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: registry.example/lab/rig:2026-12   # your build of rig, with your laws
          command: ["sh", "-c"]
          args:
            - exec rig sweep /sweeps/thesis-under-noise.toml --shard "$JOB_COMPLETION_INDEX/12" --out /sweeps/out --jobs 2
          resources:
            requests: { cpu: "2", memory: 1Gi }    # one CPU per run in flight (--jobs)
            limits: { cpu: "2", memory: 1Gi }
          volumeMounts:
            - { name: sweeps, mountPath: /sweeps }
      volumes:
        - name: sweeps
          persistentVolumeClaim:
            claimName: rig-sweeps   # ReadWriteMany: every pod writes its shard, the merge reads them all
