// Decodes a hierarchy chunk (GET tiles/hierarchy/KEY.bin; storage/tile_server.h
// documents the format): the nodes of a few levels below the chunk's root,
// breadth first, each node's children in octant order, so keys follow from
// the root's key and the child masks.
const MAGIC = 'LMH1';
export const HEADER_BYTES = 88;
export const RECORD_BYTES = 40;
export const INNER = 0;
export const LEAF = 1;
export const PROXY = 2; // children in the chunk rooted at this node

// u64 as the 16-digit hex the node URLs and hierarchy.json use.
function hex64(view, offset) {
  const lo = view.getUint32(offset, true);
  const hi = view.getUint32(offset + 4, true);
  return hi.toString(16).padStart(8, '0') + lo.toString(16).padStart(8, '0');
}

export function parseKey(key) {
  const [d, x, y, z] = key.split('-').map(Number);
  return { depth: d, x, y, z };
}

export function decodeChunk(buffer, rootKey) {
  const view = new DataView(buffer);
  const magic = String.fromCharCode(...new Uint8Array(buffer, 0, 4));
  if (magic !== MAGIC) throw new Error(`not a Limner hierarchy chunk (magic '${magic}')`);
  const n = view.getUint32(4, true);
  const recordBytes = view.getUint32(8, true);
  const headerBytes = view.getUint32(12, true);
  if (recordBytes !== RECORD_BYTES || headerBytes !== HEADER_BYTES)
    throw new Error(`unknown hierarchy chunk layout ${headerBytes}/${recordBytes}`);
  if (buffer.byteLength !== headerBytes + n * recordBytes)
    throw new Error(`hierarchy chunk size ${buffer.byteLength}, expected ${headerBytes + n * recordBytes}`);
  const cubeOrigin = [view.getFloat64(16, true), view.getFloat64(24, true), view.getFloat64(32, true)];
  const cubeSize = view.getFloat64(40, true);
  const grid = view.getUint32(48, true);
  const header = {
    cubeOrigin,
    cubeSize,
    grid,
    spacing: cubeSize / grid,
    levels: view.getUint32(52, true),
    identity: hex64(view, 56),
    points: Number(view.getBigUint64(64, true)),
    nodes: view.getUint32(72, true),
    tiles: view.getUint32(76, true),
    coloredTiles: view.getUint32(80, true),
  };
  const keys = [parseKey(rootKey)];
  const records = [];
  for (let i = 0; i < n; i++) {
    const o = headerBytes + i * recordBytes;
    const k = keys[i];
    if (!k) throw new Error(`hierarchy chunk ${rootKey}: record ${i} has no parent`);
    const type = view.getUint8(o);
    const mask = view.getUint8(o + 1);
    const bounds = new Array(6);
    for (let a = 0; a < 6; a++) bounds[a] = view.getFloat32(o + 16 + 4 * a, true);
    records.push({
      key: `${k.depth}-${k.x}-${k.y}-${k.z}`,
      depth: k.depth,
      type,
      mask,
      points: view.getUint32(o + 4, true),
      version: hex64(view, o + 8),
      bounds, // relative to cubeOrigin
    });
    if (type === INNER)
      for (let c = 0; c < 8; c++)
        if (mask & (1 << c))
          keys.push({
            depth: k.depth + 1,
            x: 2 * k.x + ((c >> 2) & 1),
            y: 2 * k.y + ((c >> 1) & 1),
            z: 2 * k.z + (c & 1),
          });
  }
  if (keys.length !== n)
    throw new Error(`hierarchy chunk ${rootKey}: masks announce ${keys.length} nodes, ${n} sent`);
  return { header, records };
}
