# The evaluator logs in as role evaluator: only its own secret is mounted, as /run/secrets/tat/credentials.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: evaluator
spec:
  template:
    spec:
      containers:
        - name: evaluator
          env:
            - name: TAT_CREDENTIALS
              value: /run/secrets/tat/credentials
          volumeMounts:
            - name: access
              mountPath: /run/secrets/tat
              readOnly: true
      volumes:
        - name: access
          secret:
            secretName: tat-access
            items:
              - {key: evaluator.secret, path: credentials}
