# The API key; empty = authentication off. To require one, replace this Secret from your own overlay
# without committing the key:
#   secretGenerator:
#     - name: fishdreamer-api-key
#       behavior: replace
#       envs: [api-key.env]          # api-key=..., kept out of git
#   generatorOptions: {disableNameSuffixHash: true}
apiVersion: v1
kind: Secret
metadata:
  name: fishdreamer-api-key
type: Opaque
stringData:
  api-key: ""
