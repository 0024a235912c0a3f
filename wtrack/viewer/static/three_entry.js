// The parts of three.js the viewer uses, bundled into three.bundle.min.js by build_three.sh.
export {
  BufferAttribute, BufferGeometry, CanvasTexture, Color, CylinderGeometry, GridHelper, Group, InstancedMesh,
  LineBasicMaterial, LineSegments, Matrix4, MeshBasicMaterial, PerspectiveCamera, Quaternion, Scene, SphereGeometry,
  Sprite, SpriteMaterial, Vector3, WebGLRenderer,
} from 'three';
export { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
