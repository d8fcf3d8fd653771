// Decodes a binary LOD node (storage/tile_server.h documents the format).
// Arrays are views into the response buffer: no copy.
export const NO_IMAGE = 0xffff;
const HEADER_BYTES = 64;
const pad4 = (n) => (n + 3) & ~3;

export function decodeNode(buffer) {
  const view = new DataView(buffer);
  const magic = String.fromCharCode(...new Uint8Array(buffer, 0, 4));
  if (magic !== 'LMN1') throw new Error(`not a Limner node (magic '${magic}')`);
  const n = view.getUint32(4, true);
  const headerBytes = view.getUint32(12, true);
  if (headerBytes !== HEADER_BYTES) throw new Error(`unknown node header size ${headerBytes}`);
  const origin = [view.getFloat64(16, true), view.getFloat64(24, true), view.getFloat64(32, true)];
  const scale = view.getFloat64(40, true);
  const colored = view.getUint32(48, true);
  let offset = HEADER_BYTES;
  const take = (Type, count, bytesPer) => {
    const array = new Type(buffer, offset, count);
    offset += pad4(count * bytesPer);
    return array;
  };
  const position = take(Uint16Array, 3 * n, 2);
  const rgb = take(Uint8Array, 3 * n, 1);
  const image = take(Uint16Array, n, 2);
  const score = take(Uint8Array, n, 1);
  const sourceIndex = take(Uint32Array, n, 4);
  if (offset !== buffer.byteLength) throw new Error(`node size ${buffer.byteLength}, expected ${offset}`);
  return { count: n, origin, scale, colored, position, rgb, image, score, sourceIndex };
}
