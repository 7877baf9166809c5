# A hoverguard campaign as a Kubernetes indexed Job: each pod flies one shard.
# UNTESTED: no Kubernetes cluster was available where hoverguard is built.
#
# Kubernetes gives each pod its index in JOB_COMPLETION_INDEX but not the
# count, so `--shard auto/N` names it; N must equal .spec.completions.
# Every pod writes /out/shard-I-of-N.json to a shared volume; a pod that is
# restarted finds its shard there and does not fly it again. Merge when the
# Job is complete:
#   runtime merge /out/shard-*-of-16.json --out /out/merged
apiVersion: batch/v1
kind: Job
metadata:
  name: hoverguard-campaign
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: hoverguard:latest   # an image with the built `runtime` on PATH
          command: ["runtime"]
          args: ["sim", "--scenario", "paper-sim", "--seeds", "0..1000000",
                 "--controller", "all", "--shard", "auto/16", "--out", "/out"]
          resources:
            requests: {cpu: "2", memory: "1Gi"}
            limits: {cpu: "2", memory: "2Gi"}
          volumeMounts:
            - {name: out, mountPath: /out}
      volumes:
        - name: out
          persistentVolumeClaim:
            claimName: hoverguard-out   # ReadWriteMany, shared by every pod
