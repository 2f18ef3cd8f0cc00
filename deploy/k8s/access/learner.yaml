# The learner logs in as role learner: only its own secret is mounted, as /run/secrets/tat/credentials.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
spec:
  template:
    spec:
      containers:
        - name: learner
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
              - {key: learner.secret, path: credentials}
