// Point rendering: one shader for every color mode (merged/first/mean use
// the node's rgb; the heat map and source-image modes derive colors from
// the score and image id attributes, so switching to them costs nothing),
// size attenuated by distance and node spacing; and the eye-dome lighting
// pass (Boucheny 2009, as Potree does it) over the depth buffer.
import * as THREE from 'three';

export const DISPLAY_MODES = { rgb: 0, score: 1, image: 2 };

// Uniforms shared by every node's material (each node adds its spacing).
export function createSharedUniforms() {
  return {
    displayMode: { value: DISPLAY_MODES.rgb },
    pointSize: { value: 2.5 },
    screenScale: { value: 500 }, // pixels per world unit at distance 1
    minPixels: { value: 1.5 },
    maxPixels: { value: 24 },
    // The heat map spans 0 .. this score (the loaded points' 95th
    // percentile): scores are products of three decays and rarely near 1.
    scoreMax: { value: 1 },
  };
}

const vertexShader = /* glsl */ `
  in float imageId;
  in float score;
  uniform int displayMode;
  uniform float scoreMax;
  uniform float pointSize;
  uniform float screenScale;
  uniform float minPixels;
  uniform float maxPixels;
  uniform float spacing;
  out vec3 vColor;

  vec3 heat(float t) { // blue -> cyan -> green -> yellow -> red
    t = clamp(t, 0.0, 1.0);
    return clamp(vec3(1.5 - abs(4.0 * t - 3.0), 1.5 - abs(4.0 * t - 2.0), 1.5 - abs(4.0 * t - 1.0)), 0.0, 1.0);
  }
  vec3 hue(float id) { // a distinct, stable color per image
    float h = fract(id * 0.61803398875);
    vec3 k = vec3(1.0, 2.0 / 3.0, 1.0 / 3.0);
    return clamp(abs(fract(h + k) * 6.0 - 3.0) - 1.0, 0.0, 1.0) * 0.8 + 0.15;
  }

  void main() {
    vec4 mv = modelViewMatrix * vec4(position, 1.0);
    gl_Position = projectionMatrix * mv;
    // A point covers about its node's spacing: the disc size follows it, so
    // coarse levels have no holes and fine ones stay crisp.
    float px = pointSize * spacing * screenScale / max(-mv.z, 1e-3);
    gl_PointSize = clamp(px, minPixels, maxPixels);
    bool uncolored = imageId > 65534.5;
    if (displayMode == 1) {
      vColor = uncolored ? vec3(0.25) : heat(score / scoreMax);
    } else if (displayMode == 2) {
      vColor = uncolored ? color * 0.5 : hue(imageId);
    } else {
      vColor = color;
    }
  }
`;

const fragmentShader = /* glsl */ `
  in vec3 vColor;
  out vec4 outColor;
  void main() {
    vec2 c = gl_PointCoord * 2.0 - 1.0;
    if (dot(c, c) > 1.0) discard; // round points
    outColor = vec4(vColor, 1.0);
  }
`;

export function createPointMaterial(shared, spacing) {
  return new THREE.ShaderMaterial({
    glslVersion: THREE.GLSL3,
    uniforms: { ...shared, spacing: { value: spacing } },
    vertexShader,
    fragmentShader,
    vertexColors: true,
  });
}

// Eye-dome lighting: darkens a pixel by how much nearer its neighbours are
// (in log depth), which outlines shapes in uncolored or flat-colored clouds.
export class EyeDome {
  constructor(renderer) {
    this.renderer = renderer;
    this.target = new THREE.WebGLRenderTarget(1, 1, {
      depthTexture: new THREE.DepthTexture(1, 1, THREE.FloatType),
      depthBuffer: true,
    });
    this.material = new THREE.ShaderMaterial({
      glslVersion: THREE.GLSL3,
      uniforms: {
        colorTexture: { value: this.target.texture },
        depthTexture: { value: this.target.depthTexture },
        texel: { value: new THREE.Vector2(1, 1) },
        near: { value: 0.1 },
        far: { value: 1000 },
        strength: { value: 1.0 },
        radius: { value: 1.4 },
      },
      vertexShader: /* glsl */ `
        out vec2 vUv;
        void main() { vUv = uv; gl_Position = vec4(position.xy, 0.0, 1.0); }
      `,
      fragmentShader: /* glsl */ `
        uniform sampler2D colorTexture;
        uniform sampler2D depthTexture;
        uniform vec2 texel;
        uniform float near, far, strength, radius;
        in vec2 vUv;
        out vec4 outColor;
        float logDepth(vec2 uv) {
          float d = texture(depthTexture, uv).r;
          if (d >= 1.0) return -1.0; // background
          float z = (2.0 * near * far) / (far + near - (d * 2.0 - 1.0) * (far - near));
          return log2(z);
        }
        void main() {
          vec4 color = texture(colorTexture, vUv);
          float center = logDepth(vUv);
          if (center < 0.0) { outColor = color; return; }
          float sum = 0.0;
          for (int i = 0; i < 8; i++) {
            float a = float(i) * 0.78539816;
            float n = logDepth(vUv + vec2(cos(a), sin(a)) * texel * radius);
            sum += n < 0.0 ? 0.1 : max(0.0, center - n); // background: a faint silhouette
          }
          float shade = exp(-sum / 8.0 * 300.0 * strength * 0.1);
          outColor = vec4(color.rgb * shade, 1.0);
        }
      `,
      depthTest: false,
      depthWrite: false,
    });
    this.quad = new THREE.Mesh(new THREE.PlaneGeometry(2, 2), this.material);
    this.quadScene = new THREE.Scene();
    this.quadScene.add(this.quad);
    this.quadCamera = new THREE.OrthographicCamera(-1, 1, 1, -1, 0, 1);
  }

  setSize(width, height) {
    this.target.setSize(width, height);
    this.material.uniforms.texel.value.set(1 / width, 1 / height);
  }

  render(scene, camera) {
    this.material.uniforms.near.value = camera.near;
    this.material.uniforms.far.value = camera.far;
    this.renderer.setRenderTarget(this.target);
    this.renderer.clear();
    this.renderer.render(scene, camera);
    this.renderer.setRenderTarget(null);
    this.renderer.render(this.quadScene, this.quadCamera);
  }
}
